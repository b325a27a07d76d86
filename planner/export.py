"""Mission files from a plan: QGroundControl .plan, QGC WPL 110, GeoJSON and KML (pure: data in,
maps and text out; `uav-plan export` writes them).

Every path is closed, so a mission flies it as a loop: take off at home (the depot, else the
path's first sensor), fly the sensors in order and back to the first one, then a DO_JUMP to the
first waypoint repeats the loop. Altitudes are metres above home (MAV_FRAME_GLOBAL_RELATIVE_ALT).
Coordinates leave the local frame through planner.geodesy.from_enu, the inverse of the
projection the readers apply, with 8 decimals of a degree (about 1 mm).

The field names follow what QGroundControl's loader requires (MissionController::
_loadJsonMissionFileV2, MissionItem::load, SimpleMissionItem::load, PlanMasterController, QGC's
"Plan File Format" page) and the WPL layout of mavlink.io's "File Formats" page; GeoJSON is
RFC 7946 ([lon, lat] order) and KML is OGC KML 2.2.
"""

from __future__ import annotations

import colorsys
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any
from xml.etree import ElementTree

from planner.geodesy import from_enu
from shared_state.plan import PlanRecord

LatLon = tuple[float, float]
Point = tuple[float, float]
FORMATS = ("qgc", "wpl", "geojson", "kml")
SUFFIXES = {"qgc": ".plan", "wpl": ".waypoints", "geojson": ".geojson", "kml": ".kml"}

# MAVLink's numbers (common.xml): commands, frames, autopilot and vehicle types.
MAV_CMD_NAV_WAYPOINT = 16
MAV_CMD_NAV_TAKEOFF = 22
MAV_CMD_DO_JUMP = 177
MAV_FRAME_GLOBAL = 0  # WPL line 0 (home): absolute altitude
MAV_FRAME_MISSION = 2  # a command with no position (DO_JUMP)
MAV_FRAME_GLOBAL_RELATIVE_ALT = 3
MAV_AUTOPILOT_ARDUPILOTMEGA = 3  # what agent.mavlink flies; QGC reads it as firmwareType
MAV_TYPE_QUADROTOR = 2
QGC_ALTITUDE_MODE_RELATIVE = 1  # QGroundControlQmlGlobal's AltitudeModeRelative (not 0)
DIGITS = 8  # decimals of a degree: 1.1 mm of latitude
KML_NS = "http://www.opengis.net/kml/2.2"
MAX_ALT_M = 10_000.0


@dataclass(frozen=True, slots=True)
class Route:
    """One UAV's closed path in degrees: its sensors (id, lat, lon) in flying order."""

    uav: str
    sensors: tuple[tuple[str, float, float], ...]
    length_m: float
    depot: LatLon | None = None

    def loop(self) -> list[LatLon]:
        """The points flown, closed: depot -> sensors -> depot, or the first sensor again."""
        pts = [(lat, lon) for _, lat, lon in self.sensors]
        if self.depot is not None:
            return [self.depot, *pts, self.depot] if pts else []
        return [*pts, pts[0]] if pts else []


@dataclass(frozen=True, slots=True)
class MissionParams:
    """How the autopilot missions fly a route: altitude above home, loops, speeds, vehicle."""

    alt_m: float = 30.0  # above home: clear of trees and masts, well under the 120 m rule
    repeat: int = 1  # DO_JUMP repeat count (the loop is flown repeat + 1 times; -1: ArduPilot forever)
    cruise_speed_mps: float = 15.0  # QGroundControl's defaults: its time and battery estimates
    hover_speed_mps: float = 5.0
    firmware_type: int = MAV_AUTOPILOT_ARDUPILOTMEGA
    vehicle_type: int = MAV_TYPE_QUADROTOR

    def __post_init__(self) -> None:
        if not (math.isfinite(self.alt_m) and 0.0 < self.alt_m <= MAX_ALT_M):
            raise ValueError(f"Expected an altitude in (0, {MAX_ALT_M:g}] m, got {self.alt_m}")
        if isinstance(self.repeat, bool) or not isinstance(self.repeat, int) \
                or not (self.repeat >= 1 or self.repeat == -1):
            raise ValueError(f"Expected a repeat count >= 1 or -1 (forever), got {self.repeat}")
        for name in ("cruise_speed_mps", "hover_speed_mps"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0.0):
                raise ValueError(f"Expected {name} > 0, got {v}")


def routes(record: PlanRecord, sensors: Mapping[str, Point], origin: LatLon) -> tuple[Route, ...]:
    """Every path of `record` in degrees; `sensors` are metres in the local frame at `origin`."""
    missing = sorted({s for p in record.paths for s in p.sensors} - set(sensors))
    if missing:
        raise ValueError(f"Expected coordinates for every sensor of the plan, missing "
                         f"{len(missing)}: {', '.join(missing[:3])}{', ...' if len(missing) > 3 else ''}")
    depot = from_enu(*record.depot, origin) if record.depot is not None else None
    return tuple(
        Route(p.uav, tuple((s, *from_enu(*sensors[s], origin)) for s in p.sensors), p.length, depot)
        for p in record.paths)


def _deg(v: float) -> float:
    return round(v, DIGITS)


@dataclass(frozen=True, slots=True)
class Item:
    """One MAVLink mission item: command, frame and its 7 parameters (None: NaN, "unchanged")."""

    command: int
    frame: int
    params: tuple[float | None, ...]


def mission_items(route: Route, params: MissionParams) -> list[Item]:
    """Takeoff at home, the closed loop as waypoints, a DO_JUMP back to the first waypoint.

    Item k is mission sequence number k + 1 (home is 0), which QGroundControl also uses as its
    doJumpId: the first waypoint is 2, the DO_JUMP's target.
    """
    loop = route.loop()
    if not loop:
        raise ValueError(f"Expected a path with sensors, {route.uav}'s is empty")
    alt = params.alt_m
    home = loop[0]
    # yaw (param 4) NaN: keep the autopilot's own yaw behaviour, as QGroundControl writes it
    items = [Item(MAV_CMD_NAV_TAKEOFF, MAV_FRAME_GLOBAL_RELATIVE_ALT,
                  (0.0, 0.0, 0.0, None, _deg(home[0]), _deg(home[1]), alt))]
    items += [Item(MAV_CMD_NAV_WAYPOINT, MAV_FRAME_GLOBAL_RELATIVE_ALT,
                   (0.0, 0.0, 0.0, None, _deg(lat), _deg(lon), alt)) for lat, lon in loop]
    items.append(Item(MAV_CMD_DO_JUMP, MAV_FRAME_MISSION,
                      (2.0, float(params.repeat), 0.0, 0.0, 0.0, 0.0, 0.0)))
    return items


def qgc_plan(route: Route, params: MissionParams = MissionParams(),
             ground_station: str = "uavfleet") -> dict[str, Any]:
    """A QGroundControl .plan map (JSON) for one UAV: mission v2, empty geofence and rally points."""
    items: list[dict[str, Any]] = []
    for k, it in enumerate(mission_items(route, params)):
        item: dict[str, Any] = {"autoContinue": True, "command": it.command, "doJumpId": k + 1,
                                "frame": it.frame, "params": list(it.params), "type": "SimpleItem"}
        if it.command != MAV_CMD_DO_JUMP:  # items with a position carry QGC's altitude keys
            item.update({"AMSLAltAboveTerrain": None, "Altitude": params.alt_m,
                         "AltitudeMode": QGC_ALTITUDE_MODE_RELATIVE})
        items.append(dict(sorted(item.items())))
    home = route.loop()[0]
    return {
        "fileType": "Plan",
        "geoFence": {"circles": [], "polygons": [], "version": 2},
        "groundStation": ground_station,
        "mission": {
            "cruiseSpeed": params.cruise_speed_mps,
            "firmwareType": params.firmware_type,
            "globalPlanAltitudeMode": QGC_ALTITUDE_MODE_RELATIVE,
            "hoverSpeed": params.hover_speed_mps,
            "items": items,
            "plannedHomePosition": [_deg(home[0]), _deg(home[1]), 0.0],
            "vehicleType": params.vehicle_type,
            "version": 2,
        },
        "rallyPoints": {"points": [], "version": 2},
        "version": 1,
    }


def _wpl_number(v: float | None, digits: int = 6) -> str:
    return f"{0.0 if v is None else v:.{digits}f}"  # WPL has no NaN: 0, as Mission Planner writes


def wpl(route: Route, params: MissionParams = MissionParams()) -> str:
    """QGC WPL 110 text for one UAV: tab-separated, line 0 home, then the mission items."""
    items = mission_items(route, params)  # raises for an empty path
    home = route.loop()[0]
    rows: list[tuple[int, int, int, int, tuple[float | None, ...]]] = [
        (0, 1, MAV_FRAME_GLOBAL, MAV_CMD_NAV_WAYPOINT,
         (0.0, 0.0, 0.0, 0.0, _deg(home[0]), _deg(home[1]), 0.0))]
    rows += [(k + 1, 0, it.frame, it.command, it.params) for k, it in enumerate(items)]
    lines = ["QGC WPL 110"]
    for index, current, frame, command, p in rows:
        cols = [str(index), str(current), str(frame), str(command),
                *(_wpl_number(v) for v in p[:4]),
                *(_wpl_number(v, DIGITS) for v in p[4:6]), _wpl_number(p[6]), "1"]
        lines.append("\t".join(cols))
    return "\n".join(lines) + "\n"


def _lonlat(lat: float, lon: float) -> list[float]:
    return [_deg(lon), _deg(lat)]


def geojson(rts: Sequence[Route], epoch: int) -> dict[str, Any]:
    """An RFC 7946 FeatureCollection: a closed LineString per path (null for an empty path),
    then a Point per sensor with its id and UAV; positions are [lon, lat]."""
    paths: list[dict[str, Any]] = []
    points: list[dict[str, Any]] = []
    for r in rts:
        loop = r.loop()
        geometry = ({"type": "LineString", "coordinates": [_lonlat(*q) for q in loop]}
                    if loop else None)
        paths.append({"type": "Feature", "geometry": geometry, "properties": {
            "uav": r.uav, "length": r.length_m, "epoch": epoch,
            "sensors": [s for s, _, _ in r.sensors],
            "depot": _lonlat(*r.depot) if r.depot is not None else None}})
        points += [{"type": "Feature", "geometry": {"type": "Point", "coordinates": _lonlat(lat, lon)},
                    "properties": {"id": s, "uav": r.uav, "order": i}}
                   for i, (s, lat, lon) in enumerate(r.sensors)]
    return {"type": "FeatureCollection", "features": paths + points}


def _kml_colour(i: int, n: int) -> str:
    """A distinct opaque colour per path, in KML's aabbggrr hex."""
    red, green, blue = colorsys.hsv_to_rgb((i / max(1, n)) % 1.0, 0.85, 0.95)
    return f"ff{round(blue * 255):02x}{round(green * 255):02x}{round(red * 255):02x}"


def _sub(parent: ElementTree.Element, tag: str, text: str | None = None) -> ElementTree.Element:
    e = ElementTree.SubElement(parent, tag)
    if text is not None:
        e.text = text
    return e


def kml(rts: Sequence[Route], epoch: int, alt_m: float = MissionParams().alt_m,
        name: str = "uav-plan") -> str:
    """A KML 2.2 Document: a Placemark/LineString per path at `alt_m` above the ground, a
    Placemark/Point per sensor (name = sensor id) on the ground; coordinates lon,lat,alt."""
    root = ElementTree.Element("kml", {"xmlns": KML_NS})
    doc = _sub(root, "Document")
    _sub(doc, "name", f"{name} epoch {epoch}")
    _sub(doc, "description", f"{len(rts)} path{'s' if len(rts) != 1 else ''}, flown {alt_m:g} m "
         "above the ground")
    for i in range(len(rts)):
        style = ElementTree.SubElement(doc, "Style", {"id": f"path-{i}"})
        line = _sub(style, "LineStyle")
        _sub(line, "color", _kml_colour(i, len(rts)))
        _sub(line, "width", "3")
    folder = _sub(doc, "Folder")
    _sub(folder, "name", "paths")
    for i, r in enumerate(rts):
        pm = _sub(folder, "Placemark")
        _sub(pm, "name", r.uav)
        _sub(pm, "description", f"{len(r.sensors)} sensors, {r.length_m:.1f} m, epoch {epoch}")
        _sub(pm, "styleUrl", f"#path-{i}")
        loop = r.loop()
        if loop:  # an empty path is a Placemark without geometry (KML allows it)
            ls = _sub(pm, "LineString")
            _sub(ls, "altitudeMode", "relativeToGround")
            _sub(ls, "coordinates", " ".join(
                f"{lon:.{DIGITS}f},{lat:.{DIGITS}f},{alt_m:g}" for lat, lon in loop))
    folder = _sub(doc, "Folder")
    _sub(folder, "name", "sensors")
    for r in rts:
        for k, (s, lat, lon) in enumerate(r.sensors, start=1):
            pm = _sub(folder, "Placemark")
            _sub(pm, "name", s)
            _sub(pm, "description", f"{r.uav}, stop {k} of {len(r.sensors)}")
            pt = _sub(pm, "Point")
            _sub(pt, "coordinates", f"{lon:.{DIGITS}f},{lat:.{DIGITS}f},0")
    ElementTree.indent(root)
    return '<?xml version="1.0" encoding="UTF-8"?>\n' + ElementTree.tostring(root, encoding="unicode") + "\n"
