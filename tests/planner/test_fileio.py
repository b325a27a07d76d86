"""The one sensor-file reader (planner, agents, harness): CSV column orders, GeoJSON ids, KML."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from planner.cli import main
from planner.fileio import InputError, read_field, read_sensors, to_enu

LATLON = {"a": (37.0, -122.0), "b": (37.001, -122.0), "c": (37.0, -121.999)}
ORIGIN = (37.0, -122.0)


def expected_metres() -> dict[str, tuple[float, float]]:
    return {s: to_enu(lat, lon, ORIGIN) for s, (lat, lon) in LATLON.items()}


def csv_text(header: list[str], row: dict[str, dict[str, str]]) -> str:
    lines = [",".join(header)]
    lines += [",".join(row[s][c.strip().lower()] for c in header) for s in sorted(row)]
    return "\n".join(lines) + "\n"


def geo_rows() -> dict[str, dict[str, str]]:
    return {s: {"id": s, "lat": str(lat), "lon": str(lon), "alt": "12", "name": f"Sensor {s}"}
            for s, (lat, lon) in LATLON.items()}


@pytest.mark.parametrize("header", [
    ["id", "lat", "lon"], ["id", "lon", "lat"], ["lon", "lat", "id"], ["ID", "Lon", "LAT"],
    [" lat ", "id", " lon"],
])
def test_csv_in_degrees_in_any_column_order(tmp_path: Path, header: list[str]) -> None:
    f = tmp_path / "f.csv"
    f.write_text(csv_text(header, geo_rows()))
    got = read_field(f, origin=ORIGIN)
    assert got.origin == ORIGIN and got.notes == ()
    for s, (x, y) in expected_metres().items():
        assert got.sensors[s] == pytest.approx((x, y), abs=1e-6)


@pytest.mark.parametrize("header", [["id", "x", "y"], ["y", "x", "id"], ["X", "Id", "Y"]])
def test_csv_in_metres_in_any_column_order(tmp_path: Path, header: list[str]) -> None:
    rows = {"a": {"id": "a", "x": "1", "y": "2"}, "b": {"id": "b", "x": "-3.5", "y": "4"}}
    f = tmp_path / "m.csv"
    f.write_text(csv_text(header, rows))
    assert read_sensors(f) == ({"a": (1.0, 2.0), "b": (-3.5, 4.0)}, None)


def test_extra_csv_columns_are_ignored_with_one_note(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    f = tmp_path / "named.csv"
    f.write_text(csv_text(["id", "name", "lon", "lat", "alt"], geo_rows()))
    got = read_field(f)
    assert len(got.notes) == 1 and "alt" in got.notes[0] and "name" in got.notes[0]
    assert sorted(got.sensors) == ["a", "b", "c"]
    # The CLI prints the reader's note, once, then its summary.
    assert main(["plan", "--sensors", str(f), "--uavs", "1", "--out", str(tmp_path / "p.json")]) == 0
    err = capsys.readouterr().err.splitlines()
    assert len(err) == 2 and err[0].startswith("uav-plan: note: ignored the CSV columns name, alt")
    assert err[1].startswith("uav-plan plan:")


def feature(coords: list[float], props: dict[str, object] | None = None,
            **top: object) -> dict[str, object]:
    return {"type": "Feature", **top, "geometry": {"type": "Point", "coordinates": coords},
            "properties": props}


def test_geojson_ids_at_the_top_level_or_in_properties(tmp_path: Path) -> None:
    doc = {"type": "FeatureCollection", "features": [
        feature([-122.0, 37.0], {"id": "a"}),
        feature([-122.0, 37.001], None, id="b"),  # RFC 7946 3.2: a feature's own id
        feature([-121.999, 37.0], {"id": "c", "note": "x"}, id="c"),  # both, agreeing
        {"type": "Feature", "geometry": {"type": "LineString",
                                         "coordinates": [[-122.0, 37.0], [-122.0, 37.001]]},
         "properties": {"uav": "uav-0"}},
        # RFC 7946 3.2: an unlocated feature, as uav-plan export writes an empty path
        {"type": "Feature", "geometry": None, "properties": {"uav": "uav-1"}},
    ]}
    f = tmp_path / "f.geojson"
    f.write_text(json.dumps(doc))
    got = read_field(f, origin=ORIGIN)
    for s, p in expected_metres().items():
        assert got.sensors[s] == pytest.approx(p, abs=1e-6)
    assert got.notes == ("ignored the features of 'f.geojson' that are not Points "
                         "(1 LineString, 1 without geometry)",)


def kml(placemarks: str, ns: str = ' xmlns="http://www.opengis.net/kml/2.2"') -> str:
    return (f'<?xml version="1.0" encoding="UTF-8"?>\n<kml{ns}><Document><name>field</name>'
            f"{placemarks}</Document></kml>\n")


def point(name: str, lat: float, lon: float, alt: str = "") -> str:
    return (f"<Placemark><name> {name} </name><description>d</description>"
            f"<Point><coordinates>\n {lon},{lat}{alt} \n</coordinates></Point></Placemark>")


@pytest.mark.parametrize("ns", [' xmlns="http://www.opengis.net/kml/2.2"',
                                ' xmlns="http://earth.google.com/kml/2.1"', ""])
def test_kml_points_with_the_placemark_name_as_id(tmp_path: Path, ns: str) -> None:
    marks = "".join(point(s, lat, lon, ",0" if s == "a" else "") for s, (lat, lon) in LATLON.items())
    line = ("<Placemark><name>uav-0</name><LineString><coordinates>-122,37,30 -122,37.001,30"
            "</coordinates></LineString></Placemark>")
    f = tmp_path / "f.kml"
    f.write_text(kml(f"<Folder>{marks}</Folder>{line}", ns))
    got = read_field(f, origin=ORIGIN)
    assert sorted(got.sensors) == ["a", "b", "c"]
    for s, p in expected_metres().items():
        assert got.sensors[s] == pytest.approx(p, abs=1e-6)
    assert got.notes == ("ignored 1 Placemark of 'f.kml' without a Point",)
    assert read_field(f).origin == pytest.approx((37.000333333, -121.999666667))


BAD = {
    "both.csv": "id,x,y,lat,lon\na,0,0,1,1\n",
    "twice.csv": "id,x,x,y\na,0,0,0\n",
    "noid.csv": "name,lat,lon\na,1,1\n",
    "long.csv": "id,x,y\na,0,0,5\n",
    "noid.geojson": json.dumps({"type": "FeatureCollection", "features": [feature([0, 0], {})]}),
    "boolid.geojson": json.dumps({"type": "FeatureCollection", "features": [feature([0, 0], None, id=True)]}),
    "twoids.geojson": json.dumps({"type": "FeatureCollection",
                                  "features": [feature([0, 0], {"id": "a"}, id="b")]}),
    "lines.geojson": json.dumps({"type": "FeatureCollection", "features": [
        {"type": "Feature", "geometry": {"type": "LineString", "coordinates": [[0, 0], [1, 1]]}}]}),
    "bad.kml": "<kml><Document>",
    "notkml.kml": "<gpx></gpx>",
    "noname.kml": kml("<Placemark><Point><coordinates>1,2</coordinates></Point></Placemark>"),
    "nocoords.kml": kml("<Placemark><name>a</name><Point></Point></Placemark>"),
    "onecoord.kml": kml("<Placemark><name>a</name><Point><coordinates>1</coordinates></Point></Placemark>"),
    "nan.kml": kml(point("a", float("nan"), 1.0)),
    "lat.kml": kml(point("a", 91.0, 1.0)),
    "dup.kml": kml(point("a", 1.0, 1.0) + point("a", 2.0, 2.0)),
    "two.kml": kml("<Placemark><name>a</name><MultiGeometry><Point><coordinates>1,2</coordinates>"
                   "</Point><Point><coordinates>1,3</coordinates></Point></MultiGeometry></Placemark>"),
    "empty.kml": kml(""),
    "bomb.kml": '<?xml version="1.0"?><!DOCTYPE kml [<!ENTITY a "aaaaaaaaaa">'
                '<!ENTITY b "&a;&a;&a;&a;&a;&a;&a;&a;&a;&a;">]><kml><Document><Placemark>'
                "<name>&b;</name><Point><coordinates>1,2</coordinates></Point></Placemark>"
                "</Document></kml>",
    "deep.kml": "<kml>" + "<Folder>" * 50_000 + "</Folder>" * 50_000 + "</kml>",
}


@pytest.mark.parametrize("name", sorted(BAD))
def test_bad_files_raise_one_line(tmp_path: Path, name: str) -> None:
    f = tmp_path / name
    f.write_text(BAD[name])
    with pytest.raises(InputError) as e:
        read_field(f)
    assert "\n" not in str(e.value) and str(e.value)
