"""Tests of cosim.network with the real netconvert."""

from __future__ import annotations

import os
import shutil
from pathlib import Path

import pytest
import sumolib

import sumo_nets
from cosim import network
from cosim.bridge import EGO_TYPE, LEAD_TYPE, vtype_xml
from cosim.network import (
    NET_DIR,
    STRAIGHT_EDGES,
    STRAIGHT_NET,
    STRAIGHT_NODES,
    build_network,
    NETWORKS,
    Road,
    build_named,
    build_straight_road,
    strip_header,
)


def test_sumo_home_is_set() -> None:
    assert os.environ.get("SUMO_HOME")
    assert (Path(os.environ["SUMO_HOME"]) / "data" / "xsd" / "nodes_file.xsd").is_file()


def test_paths_point_into_repo() -> None:
    # NET_DIR is the data package sumo_nets; in this (editable) checkout that is <repo>/sumo_nets.
    assert NET_DIR == Path(sumo_nets.__file__).resolve().parent
    assert NET_DIR == Path(__file__).resolve().parents[2] / "sumo_nets"
    for road in NETWORKS.values():
        for f in (road.nodes, road.edges, road.net):
            assert f.is_file(), f
            assert f.parent == NET_DIR, f


def test_rebuild_matches_committed_net(tmp_path: Path) -> None:
    out = build_straight_road(tmp_path / "straight.net.xml")
    assert out == (tmp_path / "straight.net.xml").resolve()
    assert strip_header(out.read_text()) == strip_header(STRAIGHT_NET.read_text())


def test_strip_header_removes_only_the_generated_comment() -> None:
    text = STRAIGHT_NET.read_text()
    stripped = strip_header(text)
    assert "generated on" in text and "netconvert" in text
    assert "generated on" not in stripped
    assert "netconvertConfiguration" not in stripped
    assert stripped.startswith('<?xml version="1.0"')
    assert '<lane id="road_0"' in stripped
    assert stripped.rstrip().endswith("</net>")
    assert len(stripped) < len(text)
    assert strip_header(stripped) == stripped


def test_committed_net_content() -> None:
    net = sumolib.net.readNet(str(STRAIGHT_NET))
    edges = net.getEdges()
    assert [e.getID() for e in edges] == ["road"]
    road = net.getEdge("road")
    assert road.getFromNode().getID() == "start"
    assert road.getToNode().getID() == "end"
    assert road.getLaneNumber() == 1
    lane = road.getLane(0)
    assert lane.getID() == "road_0"
    assert lane.getSpeed() == pytest.approx(69.45)
    assert lane.getLength() == pytest.approx(3000.0)
    assert road.getFromNode().getCoord() == pytest.approx((0.0, 0.0))
    assert road.getToNode().getCoord() == pytest.approx((3000.0, 0.0))
    assert not road.getOutgoing()  # no turnaround


def test_changed_source_is_detected(tmp_path: Path) -> None:
    """The comparison above would fail if the plain XML changed."""
    nodes = shutil.copy(STRAIGHT_NODES, tmp_path)
    edges = tmp_path / STRAIGHT_EDGES.name
    src = STRAIGHT_EDGES.read_text()
    assert 'speed="69.45"' in src
    edges.write_text(src.replace('speed="69.45"', 'speed="30.00"'))
    out = build_network(Path(nodes), edges, tmp_path / "changed.net.xml")
    assert strip_header(out.read_text()) != strip_header(STRAIGHT_NET.read_text())
    assert sumolib.net.readNet(str(out)).getLane("road_0").getSpeed() == pytest.approx(30.0)


def test_invalid_source_raises_with_netconvert_stderr(tmp_path: Path) -> None:
    """Schema validation is on: a misspelt attribute is an error."""
    nodes = shutil.copy(STRAIGHT_NODES, tmp_path)
    edges = tmp_path / STRAIGHT_EDGES.name
    edges.write_text(STRAIGHT_EDGES.read_text().replace("numLanes=", "numLanez="))
    with pytest.raises(RuntimeError, match="numLanez"):
        build_network(Path(nodes), edges, tmp_path / "bad.net.xml")


def test_main_writes_given_file(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "sub" / "x.net.xml"
    assert network.main(["straight", str(out)]) == 0
    assert strip_header(out.read_text()) == strip_header(STRAIGHT_NET.read_text())
    assert str(out) in capsys.readouterr().out


@pytest.mark.parametrize("name", sorted(NETWORKS))
def test_every_committed_network_rebuilds_identically(name: str, tmp_path: Path) -> None:
    spec = NETWORKS[name]
    out = build_named(name, tmp_path / f"{name}.net.xml")
    assert strip_header(out.read_text()) == strip_header(spec.net.read_text())
    sumo_net = sumolib.net.readNet(str(spec.net))
    road = sumo_net.getEdge("road")
    assert len(road.getLanes()) == spec.lanes
    assert road.getLength() == pytest.approx(spec.length_m)


@pytest.mark.parametrize("name", sorted(NETWORKS))
def test_registry_speed_limit_is_the_committed_lane_speed(name: str) -> None:
    """NETWORKS[name].speed_limit_mps is exactly the speed of every lane in the committed net."""
    spec = NETWORKS[name]
    lanes = sumolib.net.readNet(str(spec.net)).getEdge("road").getLanes()
    assert len(lanes) == spec.lanes
    assert [lane.getSpeed() for lane in lanes] == [spec.speed_limit_mps] * spec.lanes


def test_speed_limits_allow_the_schema_and_motorway_speeds() -> None:
    # The scenario schema allows ego speeds up to 250 km/h on the test road, and the
    # traffic road must carry 130 km/h (36.111 m/s; the old 36.11 m/s was 129.996 km/h).
    assert NETWORKS["straight"].speed_limit_mps == 69.45 > 250 / 3.6
    assert NETWORKS["multilane"].speed_limit_mps == 36.12 > 130 / 3.6


def test_ego_and_lead_vtypes_are_faster_than_every_road() -> None:
    """SUMO caps a vehicle at its vType's maxSpeed: it must not cut the ego below the road's limit."""
    vtypes = vtype_xml(None, 4.5, 4.5)
    fastest = max(road.speed_limit_mps for road in NETWORKS.values())
    for vtype in (EGO_TYPE, LEAD_TYPE):
        line = next(ln for ln in vtypes.splitlines() if f'id="{vtype}"' in ln)
        max_speed = float(line.split('maxSpeed="')[1].split('"')[0])
        assert max_speed > fastest, (vtype, max_speed, fastest)


def test_road_is_a_tuple_with_the_old_index_layout() -> None:
    for road in NETWORKS.values():
        assert isinstance(road, Road) and isinstance(road, tuple)
        assert road[:5] == (road.nodes, road.edges, road.net, road.lanes, road.length_m)
        assert road[5] == road.speed_limit_mps


def test_main_rejects_unknown_network() -> None:
    with pytest.raises(ValueError, match="allowed"):
        network.main(["nonexistent"])
