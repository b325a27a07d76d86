// uav-ctl view: draws each scene the server pushes on /events (Server-Sent Events).
// The scene (agent/ctl/scene.py) is drawn as it is: the page computes nothing about the
// fleet, it only maps metres to the SVG (north up) and fills the tables.
"use strict";
(function () {
  const NS = "http://www.w3.org/2000/svg";
  const body = document.body;
  const svg = document.getElementById("map");
  let updates = 0;

  function el(name, attrs, parent, text) {
    const e = document.createElementNS(NS, name);
    for (const [k, v] of Object.entries(attrs)) e.setAttribute(k, String(v));
    if (text !== undefined) e.textContent = text;
    if (parent) parent.appendChild(e);
    return e;
  }

  function td(tr, text, cls) {
    const c = document.createElement("td");
    if (cls) c.className = cls;
    if (text instanceof Node) c.appendChild(text); else c.textContent = text;
    tr.appendChild(c);
    return c;
  }

  function clock(ms) {
    return new Date(ms).toTimeString().slice(0, 8);
  }

  function drawMap(scene) {
    const [x0, y0, x1, y1] = scene.bounds;
    const w = x1 - x0, h = y1 - y0;
    // SVG y grows downwards: a point (x, y) in metres is drawn at (x, -y)
    svg.setAttribute("viewBox", `${x0} ${-y1} ${w} ${h}`);
    const u = Math.max(w, h) / 170; // one marker unit in metres
    svg.replaceChildren();
    const grid = el("g", { class: "grid" }, svg);
    for (const [x, label] of scene.grid.x) {
      el("line", { x1: x, x2: x, y1: -y1, y2: -y0 }, grid);
      el("text", { x: x + u * 0.5, y: -y0 - u * 0.8, "font-size": u * 2.6 }, grid, label);
    }
    for (const [y, label] of scene.grid.y) {
      el("line", { x1: x0, x2: x1, y1: -y, y2: -y }, grid);
      el("text", { x: x0 + u * 0.5, y: -y - u * 0.6, "font-size": u * 2.6 }, grid, label);
    }
    const paths = el("g", { class: "paths" }, svg);
    let drawn = 0;
    for (const p of scene.paths) {
      if (p.points.length === 0) continue;
      const pts = p.points.map((q) => `${q[0]},${-q[1]}`).join(" ");
      const cls = p.digest === scene.digest ? "path" : "path other";
      const poly = el("polygon", { points: pts, stroke: p.colour, class: cls, "data-uav": p.uav,
                                   "data-epoch": p.epoch,
                                   "data-digest": p.digest }, paths);
      el("title", {}, poly, `${p.uav}: epoch ${p.epoch}, ${p.points.length} sensors, ` +
         `${Math.round(p.length_m)} m`);
      drawn += 1;
    }
    const sensors = el("g", { class: "sensors" }, svg);
    for (const s of scene.sensors) {
      let m;
      if (s.status === "dead") {
        const a = u * 1.4;
        m = el("path", { d: `M${s.x - a},${-s.y - a}L${s.x + a},${-s.y + a}` +
                            `M${s.x - a},${-s.y + a}L${s.x + a},${-s.y - a}`,
                         class: "sensor dead" }, sensors);
      } else {
        m = el("circle", { cx: s.x, cy: -s.y, r: s.status === "new" ? u * 1.8 : u * 0.8,
                           class: `sensor ${s.status}` }, sensors);
      }
      m.setAttribute("data-id", s.id);
      el("title", {}, m, `${s.id} (${s.status}) at ${Math.round(s.x)}, ${Math.round(s.y)} m`);
    }
    if (scene.depot) {
      el("rect", { x: scene.depot[0] - u * 1.5, y: -scene.depot[1] - u * 1.5, width: u * 3,
                   height: u * 3, class: "depot" }, svg);
    }
    const uavs = el("g", { class: "uavs" }, svg);
    for (const v of scene.uavs) {
      if (v.x === undefined) continue;
      const g = el("g", { class: `uav ${v.state}`, "data-uav": v.uav,
                          transform: `translate(${v.x},${-v.y})` }, uavs);
      const mark = v.heading_deg === null
        ? el("circle", { r: u * 2, class: "uav-mark" }, g)
        : el("path", { d: `M0,${-u * 3}L${u * 2},${u * 2.2}L0,${u}L${-u * 2},${u * 2.2}Z`,
                       transform: `rotate(${v.heading_deg})`, class: "uav-mark" }, g);
      mark.setAttribute("fill", v.colour);
      el("text", { x: u * 2.6, y: -u * 1.6, "font-size": u * 3.2, class: "label",
                   fill: v.colour }, g, v.uav);
      el("title", {}, g, `${v.uav}: ${v.state}, fuel ${Math.round(100 * v.fuel)} %`);
    }
    return drawn;
  }

  function fillTables(scene) {
    const tbody = document.querySelector("#uavs tbody");
    tbody.replaceChildren();
    for (const v of scene.uavs) {
      const tr = document.createElement("tr");
      tr.className = v.state;
      tr.dataset.uav = v.uav;
      const sw = document.createElement("span");
      sw.className = "swatch";
      sw.style.background = v.colour;
      td(tr, sw);
      td(tr, v.uav);
      td(tr, v.state);
      if (v.fuel === undefined) {
        td(tr, "-");
      } else {
        const bar = document.createElement("span");
        bar.className = v.fuel < 0.25 ? "fuel low" : "fuel";
        const fill = document.createElement("span");
        fill.style.width = `${Math.round(100 * v.fuel)}%`;
        bar.appendChild(fill);
        const cell = td(tr, bar, "num");
        cell.appendChild(document.createTextNode(`${Math.round(100 * v.fuel)}%`));
      }
      td(tr, v.sensors === null || v.sensors === undefined ? "-" : String(v.sensors), "num");
      td(tr, v.epoch === null || v.epoch === undefined ? "-" : String(v.epoch), "num");
      td(tr, v.heading_deg === null || v.heading_deg === undefined ? "-"
        : `${Math.round(v.heading_deg)}°`, "num");
      tbody.appendChild(tr);
    }
    const box = document.getElementById("sides-box");
    const list = document.getElementById("sides");
    list.replaceChildren();
    box.hidden = scene.sides.length === 0;
    document.getElementById("sides-title").textContent = scene.partition
      ? "Partition: two plans coexist" : "Two plans held (a replan on its way)";
    for (const s of scene.sides) {
      const li = document.createElement("li");
      li.textContent = `${s.epoch === null ? "no plan" : "epoch " + s.epoch}: ${s.uavs.join(", ")}`;
      list.appendChild(li);
    }
    const events = document.getElementById("events");
    events.replaceChildren();
    for (const e of scene.events.slice().reverse()) { // newest first
      const li = document.createElement("li");
      li.className = e.kind;
      const t = document.createElement("span");
      t.className = "t";
      t.textContent = clock(e.time_ms);
      li.append(t, e.text);
      events.appendChild(li);
    }
    for (const k of ["alive", "new", "dead"]) {
      document.getElementById(`n-${k}`).textContent = String(scene.counts[k]);
    }
    document.getElementById("units").textContent = scene.grid.unit === "m"
      ? `grid every ${scene.grid.step_m} m (east, north)`
      : `grid every ${scene.grid.step_m} m, labelled in degrees (longitude, latitude); ` +
        `origin ${scene.origin[0]}, ${scene.origin[1]}`;
  }

  function render(scene) {
    const drawn = drawMap(scene);
    fillTables(scene);
    document.getElementById("fleet").textContent = scene.fleet;
    document.getElementById("epoch").textContent =
      scene.epoch === null ? "no plan yet" : `epoch ${scene.epoch} ${scene.digest.slice(0, 8)}`;
    document.getElementById("verdict").textContent = scene.verdict;
    const live = scene.uavs.filter((v) => v.state === "active" || v.state === "holding");
    updates += 1;
    body.dataset.uavs = String(live.length);
    body.dataset.paths = String(drawn);
    body.dataset.epoch = scene.epoch === null ? "" : String(scene.epoch);
    body.dataset.sensors = String(scene.sensors.length);
    body.dataset.agreed = String(scene.agreed);
    body.dataset.updates = String(updates);
  }

  const conn = document.getElementById("conn");
  const source = new EventSource("events");
  source.onopen = () => { body.dataset.state = "live"; conn.textContent = "live"; };
  source.onerror = () => { body.dataset.state = "reconnecting"; conn.textContent = "reconnecting"; };
  source.onmessage = (msg) => render(JSON.parse(msg.data));
})();
