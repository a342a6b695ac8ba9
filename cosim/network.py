"""SUMO road networks used by the co-simulation, and how to (re)build them.

Two networks (:data:`NETWORKS`): a straight, single-lane, 3000 m test road
(edge ``"road"``, lane ``"road_0"``, speed limit 69.45 m/s, just above the
250 km/h the scenario schema allows the ego) and a 3-lane 5000 m road for
stochastic traffic (36.12 m/s, so that 130 km/h = 36.111 m/s fits).  Their
plain-XML sources (``*.nod.xml``, ``*.edg.xml``) and the generated ``*.net.xml``
live in the data package ``sumo_nets`` (top level of the repository, shipped in
the wheel as package data and located with ``importlib.resources``).  The
generated files are committed so that simulations never depend on a build step;
:func:`build_named` and ``python -m cosim.network`` regenerate them, and the
tests check that a fresh build is identical to the committed file apart from
netconvert's header comment (see :func:`strip_header`).

Importing this module sets ``SUMO_HOME`` (if unset) to the directory of the
``eclipse-sumo`` wheel.  SUMO tools look up their XML schemas relative to
``SUMO_HOME``; without it they warn and cannot validate inputs offline.
"""

from __future__ import annotations

import os
import re
import subprocess
import sys
from importlib.resources import files
from pathlib import Path
from typing import NamedTuple

import sumo
import sumolib

if not os.environ.get("SUMO_HOME"):
    os.environ["SUMO_HOME"] = sumo.SUMO_HOME


def _net_dir() -> Path:
    """The directory of the ``sumo_nets`` data package (a real directory: SUMO reads files)."""
    where = files("sumo_nets")
    if not isinstance(where, Path):
        raise RuntimeError(
            f"the SUMO networks are not a file-system directory ({where!r}): "
            "install aeb-cosim as plain files (pip install), not as a zip archive"
        )
    return where.resolve()


NET_DIR: Path = _net_dir()
"""Directory holding the plain-XML sources and the generated SUMO networks (package ``sumo_nets``)."""

STRAIGHT_NODES: Path = NET_DIR / "straight.nod.xml"
"""Plain-XML nodes of the straight road: ``start`` at (0, 0), ``end`` at (3000, 0), m."""

STRAIGHT_EDGES: Path = NET_DIR / "straight.edg.xml"
"""Plain-XML edge of the straight road: ``road``, 1 lane, 69.45 m/s (250.02 km/h)."""

STRAIGHT_NET: Path = NET_DIR / "straight.net.xml"
"""The committed, generated SUMO network of the straight road."""

MULTILANE_NODES: Path = NET_DIR / "multilane.nod.xml"
"""Plain-XML nodes of the multi-lane road: ``start`` at (0, 0), ``end`` at (5000, 0), m."""

MULTILANE_EDGES: Path = NET_DIR / "multilane.edg.xml"
"""Plain-XML edge of the multi-lane road: ``road``, 3 lanes, 36.12 m/s (130.03 km/h)."""

MULTILANE_NET: Path = NET_DIR / "multilane.net.xml"
"""The committed, generated SUMO network of the multi-lane road (stochastic traffic)."""


class Road(NamedTuple):
    """One committed network: its files and the figures the simulation relies on.

    A tuple, so that index access keeps working (``road[3]`` is ``lanes``,
    ``road[4]`` is ``length_m``).  ``speed_limit_mps`` is the lane speed written
    in the committed ``net`` file (a test reads it back with sumolib).
    """

    nodes: Path
    """Plain-XML nodes (``*.nod.xml``)."""
    edges: Path
    """Plain-XML edges (``*.edg.xml``)."""
    net: Path
    """The committed, generated network (``*.net.xml``)."""
    lanes: int
    """Number of lanes of the edge ``road``."""
    length_m: float
    """Length of the edge ``road``, m."""
    speed_limit_mps: float
    """Speed limit of every lane of ``road``, m/s."""


#: The committed networks by name.  The straight road allows 69.45 m/s (250.02 km/h, just
#: above the 250 km/h the scenario schema allows the ego: a 180 km/h motorway AEB test fits);
#: the 3-lane road allows 36.12 m/s, so that 130 km/h (36.111 m/s) fits.
NETWORKS: dict[str, Road] = {
    "straight": Road(STRAIGHT_NODES, STRAIGHT_EDGES, STRAIGHT_NET, 1, 3000.0, 69.45),
    "multilane": Road(MULTILANE_NODES, MULTILANE_EDGES, MULTILANE_NET, 3, 5000.0, 36.12),
}

#: Name of the one lane of the straight road.
STRAIGHT_LANE_ID = "road_0"
#: Name of the one edge of the straight road.
STRAIGHT_EDGE_ID = "road"
#: Length of the straight road, m.
STRAIGHT_LENGTH_M = 3000.0

# netconvert options besides the input/output files.
#
# * ``-X local``: validate every input against the XML schema shipped in
#   ``$SUMO_HOME/data/xsd`` (our inputs declare their schema).  ``-X always``
#   would also fail on inputs without a schema declaration, but with SUMO 1.28
#   it rejects even our valid, schema-declaring plain-XML node/edge files
#   ("no declaration found for element 'nodes'"; the docs say "always"
#   pre-parses only the net/route/additional schemas).  With ``local`` a
#   misspelt attribute is still an error (tested).
# * ``--no-turnarounds``: no U-turn connection at the dead ends.
# * ``--no-internal-links``: a single edge needs no junction-internal lanes.
# * ``--offset.disable-normalization``: keep the node coordinates exactly as
#   written (the lane then starts at x = 0).
_NETCONVERT_OPTIONS: tuple[str, ...] = (
    "--xml-validation",
    "local",
    "--no-turnarounds",
    "true",
    "--no-internal-links",
    "true",
    "--offset.disable-normalization",
    "true",
)

# netconvert writes one leading comment "<!-- generated on <timestamp> by
# Eclipse SUMO netconvert <version> ... <configuration incl. file paths> -->".
_HEADER_RE = re.compile(r"<!--\s*generated on .*?-->[ \t]*\r?\n?", re.DOTALL)


def _relative_to(path: Path, base: Path) -> str:
    """``path`` relative to ``base`` if it lies inside, else absolute."""
    try:
        return str(path.relative_to(base))
    except ValueError:
        return str(path)


def build_network(node_file: Path, edge_file: Path, out_file: Path) -> Path:
    """Run netconvert on plain-XML nodes and edges.

    Parameters
    ----------
    node_file, edge_file
        Plain-XML inputs (``*.nod.xml``, ``*.edg.xml``) declaring their schema.
    out_file
        Where to write the ``.net.xml``; parent directories are created.

    Returns
    -------
    Path
        The absolute path of the written network.

    Raises
    ------
    RuntimeError
        If netconvert exits with a non-zero status (the message carries
        netconvert's stderr), e.g. because an input fails schema validation.
    """
    node_file, edge_file = Path(node_file).resolve(), Path(edge_file).resolve()
    out = Path(out_file).resolve()
    out.parent.mkdir(parents=True, exist_ok=True)
    # Run next to the inputs and name files relative to them where possible:
    # the names end up in the header comment of the (committed) output.
    cwd = node_file.parent
    cmd = [
        sumolib.checkBinary("netconvert"),
        "--node-files",
        _relative_to(node_file, cwd),
        "--edge-files",
        _relative_to(edge_file, cwd),
        *_NETCONVERT_OPTIONS,
        "--output-file",
        _relative_to(out, cwd),
    ]
    proc = subprocess.run(cmd, cwd=cwd, capture_output=True, text=True)
    if proc.returncode != 0:
        raise RuntimeError(
            f"netconvert failed with exit code {proc.returncode}:\n{' '.join(cmd)}\n{proc.stderr.strip()}"
        )
    return out


def build_straight_road(out_file: Path | None = None) -> Path:
    """Build the straight single-lane road (``build_named("straight", out_file)``)."""
    return build_named("straight", out_file)


def strip_header(text: str) -> str:
    """Remove netconvert's generated header comment from a network file.

    The comment holds the build timestamp, the SUMO version and the
    netconvert configuration (including the output path), so it differs
    between two otherwise identical builds.  Everything else is kept.

    Parameters
    ----------
    text
        Contents of a ``.net.xml`` file.

    Returns
    -------
    str
        ``text`` without its first ``<!-- generated on ... -->`` comment.
    """
    return _HEADER_RE.sub("", text, count=1)


def build_named(name: str, out_file: Path | None = None) -> Path:
    """Build one of :data:`NETWORKS` (by default over its committed .net.xml)."""
    if name not in NETWORKS:
        raise ValueError(f"unknown network {name!r}: allowed {sorted(NETWORKS)}")
    road = NETWORKS[name]
    return build_network(road.nodes, road.edges, road.net if out_file is None else Path(out_file))


def main(argv: list[str] | None = None) -> int:
    """Rebuild the committed networks (``python -m cosim.network [NAME [OUT]]``).

    Parameters
    ----------
    argv
        Optional network name (default: all of :data:`NETWORKS`) and output path.

    Returns
    -------
    int
        Process exit status, 0 on success.
    """
    args = sys.argv[1:] if argv is None else argv
    names = [args[0]] if args else list(NETWORKS)
    for name in names:
        out = build_named(name, Path(args[1]) if len(args) > 1 else None)
        print(f"wrote {out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
