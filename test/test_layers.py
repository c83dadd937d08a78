"""The package's imports go one way: no import cycle, no upward import, peers independent.

The imports are read from the source with `ast` (nothing is imported, so no side effects and
no ROS needed): every ``import``/``from ... import`` of an exo_ros module, at module level, in
a function (a lazy import is still a dependency) or under ``if TYPE_CHECKING:`` (a type is
one too). ``from exo_ros.canbus import ak_v3`` is an edge to the module ``exo_ros.canbus.ak_v3``;
``from exo_ros.canbus import MitCommand`` one to the package ``exo_ros.canbus``.

The layers, lowest first. A module may import its own unit and any unit of a lower layer; a
unit of the same layer is a peer it must not know (so control, the bus I/O and recording stay
independent of each other), and a higher layer never. Every module of the package belongs to
exactly one unit: ``a.b`` names one module, ``a.b.*`` a package and everything in it (the
longest match wins). So a new module is placed here when it is added, and a new module of
canbus, whose modules are listed one by one, must say whether it is wire format or bus I/O.

layer        units                                 why here
-----------  ------------------------------------  ---------------------------------------------
base         errors, package root                  the exception tree: imports no exo_ros module
schema       schema                                configuration field specs, ConfigError, YAML
foundations  model, canbus wire, realtime,         mechanics, the motors' wire format, the OS
             publish_rate                          real-time calls, a loop's publication
                                                   rate: pure, independent
patient      patient                               the patient file: the leg's model and limits
configured   device, safety, urdf, paper_report,   what the patient and the motor specs give
             view                                  (view: the leg's frames from a URDF)
records      diagnostics                           the typed diagnostic records (and the e-stop's)
                                                   that the units above report with
domain       control, canbus I/O                   the control law and the bus (driver, emulator,
                                                   polling, homing record, self-test): peers, so
                                                   control never depends on I/O
composition  calibration, sim, master,             a domain unit with the configuration: the
             slave_cycle, recording                homing record on the device, the plant on
                                                   emulated motors, the master leg, the loop;
                                                   the bags and what is read from them (what
                                                   the domain publishes)
runtime      driver supervisor, console            the driver's policy over the bus, the device,
                                                   the homing record and the tick times; the
                                                   console's words, requests, actions and page
nodes        nodes                                 rclpy adapters over the core
cli          cli                                   entry points (exo_sim, exo_estop start nodes)
"""

from __future__ import annotations

import ast
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path

from paths import ROOT


@dataclass(frozen=True)
class Layer:
    """One row of the table: its units (name → modules, ``a.b`` or ``a.b.*``) and why."""

    name: str
    why: str
    units: Mapping[str, tuple[str, ...]]


#: The bus's wire format and the motor model: no bus is opened here.
CANBUS_WIRE = ("exo_ros.canbus", "exo_ros.canbus.errors", "exo_ros.canbus.ak_mit",
               "exo_ros.canbus.ak_v3", "exo_ros.canbus.specs", "exo_ros.canbus.protocol",
               "exo_ros.canbus.joint_map", "exo_ros.canbus.frame_classifier",
               "exo_ros.canbus.pacing", "exo_ros.canbus.speed_check", "exo_ros.canbus.cia402")
#: What talks to a bus (or to the homing files beside the device file).
CANBUS_IO = ("exo_ros.canbus.bus", "exo_ros.canbus.poll", "exo_ros.canbus.driver",
             "exo_ros.canbus.emulator", "exo_ros.canbus.homing", "exo_ros.canbus.selftest",
             "exo_ros.canbus.cia402_link", "exo_ros.canbus.cia402_selftest")

LAYERS: tuple[Layer, ...] = (
    Layer("base", "the exception tree: imports no exo_ros module",
          {"errors": ("exo_ros.errors",), "package root": ("exo_ros",)}),
    Layer("schema", "configuration field specs, ConfigError, YAML reading",
          {"schema": ("exo_ros.schema", "exo_ros.schema.*")}),
    Layer("foundations", "mechanics, the motors' wire format, the OS real-time calls",
          {"model": ("exo_ros.model.*",), "canbus wire": CANBUS_WIRE,
           "realtime": ("exo_ros.realtime",), "publish_rate": ("exo_ros.publish_rate",)}),
    Layer("patient", "the patient file: the leg's model with its limits",
          {"patient": ("exo_ros.patient",)}),
    Layer("configured", "what the patient and the motor specs give",
          {"device": ("exo_ros.device",), "safety": ("exo_ros.safety.*",),
           "urdf": ("exo_ros.urdf",), "paper_report": ("exo_ros.paper_report.*",),
           "view": ("exo_ros.view.*",)}),
    Layer("records", "the typed diagnostic records the units above report with",
          {"diagnostics": ("exo_ros.diagnostics",),
           "driver keys": ("exo_ros.canbus.diagnostic_keys",)}),
    Layer("domain", "control and the bus I/O: peers, so control never depends on I/O",
          {"control": ("exo_ros.control.*",), "canbus I/O": CANBUS_IO}),
    Layer("composition", "a domain unit combined with the configuration",
          {"calibration": ("exo_ros.calibration",), "sim": ("exo_ros.sim.*",),
           "master": ("exo_ros.master.*",), "slave_cycle": ("exo_ros.slave_cycle",),
           "recording": ("exo_ros.recording.*",)}),
    Layer("runtime", "the driver's policy over the bus, the device and the homing record; the "
          "console's words, requests and actions over the patients directory and the reports",
          {"driver supervisor": ("exo_ros.canbus.supervisor",),
           "console": ("exo_ros.console.*",)}),
    Layer("nodes", "rclpy adapters over the core", {"nodes": ("exo_ros.nodes.*",)}),
    Layer("cli", "entry points; exo_sim and exo_estop start nodes", {"cli": ("exo_ros.cli.*",)}),
)


def package_modules(root: Path, package: str) -> dict[str, Path]:
    """Module name → file of every module of `package` under `root`, found on disk."""
    out = {}
    for path in sorted((root / package).rglob("*.py")):
        parts = path.relative_to(root).with_suffix("").parts
        out[".".join(parts).removesuffix(".__init__")] = path
    return out


def imports_of(name: str, path: Path, modules: Iterable[str], package: str) -> set[str]:
    """The `package` modules that module `name` (file `path`) imports, anywhere in it."""
    known = set(modules)
    base = name if path.name == "__init__.py" else name.rpartition(".")[0]
    found = set()
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Import):
            targets = [alias.name for alias in node.names]
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                anchor = ".".join(base.split(".")[: len(base.split(".")) - node.level + 1])
                module = f"{anchor}.{node.module}" if node.module else anchor
            else:
                module = node.module or ""
            targets = [f"{module}.{a.name}" if f"{module}.{a.name}" in known else module
                       for a in node.names]
        else:
            continue
        for target in targets:
            while target and target not in known:  # `import exo_ros.x.y` names a module
                target = target.rpartition(".")[0]
            if target and target != name and target.split(".")[0] == package:
                found.add(target)
    return found


def import_graph(root: Path, package: str) -> dict[str, set[str]]:
    """Module → the package modules it imports."""
    modules = package_modules(root, package)
    return {name: imports_of(name, path, modules, package) for name, path in modules.items()}


def cycles(graph: Mapping[str, set[str]]) -> list[list[str]]:
    """Each strongly connected set of more than one module, as one cycle through it."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    found: list[list[str]] = []

    def visit(v: str) -> None:  # Tarjan
        index[v] = low[v] = len(index)
        stack.append(v)
        on_stack.add(v)
        for w in sorted(graph.get(v, ())):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on_stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            component = []
            while True:
                w = stack.pop()
                on_stack.discard(w)
                component.append(w)
                if w == v:
                    break
            if len(component) > 1:
                found.append(_cycle_through(sorted(component), graph))

    for v in sorted(graph):
        if v not in index:
            visit(v)
    return found


def _cycle_through(component: Sequence[str], graph: Mapping[str, set[str]]) -> list[str]:
    """A path start → ... → start inside one strongly connected component (breadth first)."""
    start, members = component[0], set(component)
    paths = {start: [start]}
    queue = [start]
    while queue:
        v = queue.pop(0)
        for w in sorted(graph[v] & members):
            if w == start:
                return [*paths[v], start]
            if w not in paths:
                paths[w] = [*paths[v], w]
                queue.append(w)
    raise AssertionError(f"no cycle through {start}")  # cannot happen in a component


def unit_of(module: str, layers: Sequence[Layer]) -> tuple[int, str] | None:
    """(layer index, unit name) of `module`: the unit with the longest matching pattern
    (``a.b``: that module; ``a.b.*``: the package a.b and its modules)."""
    best: tuple[int, int, str] | None = None
    for i, layer in enumerate(layers):
        for unit, patterns in layer.units.items():
            for pattern in patterns:
                package = pattern.removesuffix(".*")
                matches = module == package or (
                    pattern.endswith(".*") and module.startswith(package + "."))
                if matches and (best is None or len(package) > best[0]):
                    best = (len(package), i, unit)
    return None if best is None else (best[1], best[2])


def layer_violations(graph: Mapping[str, set[str]], layers: Sequence[Layer]) -> list[str]:
    """One line per import that goes up a layer or to a peer unit, and per unplaced module."""
    out = []
    for module in sorted(graph):
        here = unit_of(module, layers)
        if here is None:
            out.append(f"{module} is in no layer: add it to LAYERS in test/test_layers.py")
            continue
        for target in sorted(graph[module]):
            there = unit_of(target, layers)
            if there is None or there[1] == here[1]:
                continue
            if there[0] > here[0]:
                out.append(f"{module} imports {target} (layer {layers[there[0]].name} above "
                           f"{layers[here[0]].name})")
            elif there[0] == here[0]:
                out.append(f"{module} imports {target} (peers in layer {layers[here[0]].name}: "
                           f"{here[1]} must not depend on {there[1]})")
    return out


GRAPH = import_graph(ROOT, "exo_ros")


def test_the_walk_sees_the_package() -> None:
    """Not vacuous: the modules and the edges the code is known to have are found, lazy and
    re-exported ones included."""
    assert {"exo_ros.canbus.driver", "exo_ros.nodes.exo_slave", "exo_ros.calibration"} <= set(
        GRAPH)
    assert "exo_ros.canbus.driver" in GRAPH["exo_ros.slave_cycle"]
    assert "exo_ros.device" in GRAPH["exo_ros.calibration"]
    assert "exo_ros.canbus.ak_v3" in GRAPH["exo_ros.canbus.emulator"]  # from canbus import ak_v3
    assert "exo_ros.paper_report" in GRAPH["exo_ros.cli.exo_model"]  # inside a function


def test_no_import_cycle() -> None:
    found = cycles(GRAPH)
    assert not found, "import cycles:\n" + "\n".join(" → ".join(c) for c in found)


def test_no_upward_import_and_peers_independent() -> None:
    found = layer_violations(GRAPH, LAYERS)
    assert not found, "layering:\n" + "\n".join(found)


def test_every_unit_has_a_module() -> None:
    """A unit that matches nothing is a typo or a module that moved: the table is stale."""
    empty = [unit for layer in LAYERS for unit in layer.units
             if not any(unit_of(m, LAYERS) == (LAYERS.index(layer), unit) for m in GRAPH)]
    assert not empty, f"units without a module: {empty}"


def test_the_checks_find_what_they_look_for(tmp_path: Path) -> None:
    """On a made-up package: a lazy cycle, a TYPE_CHECKING import upwards, a peer import, a
    relative import and an unplaced module are each reported, in the table's words."""
    pkg = tmp_path / "toy"
    (pkg / "low").mkdir(parents=True)
    (pkg / "mid").mkdir()
    files = {
        "__init__.py": "",
        "low/__init__.py": "",
        "low/a.py": "def f():\n    from toy.low import b\n",
        "low/b.py": "from typing import TYPE_CHECKING\nif TYPE_CHECKING:\n"
                    "    from toy.mid.c import C\nfrom . import a\n",
        "mid/__init__.py": "",
        "mid/c.py": "from ..low import a\nimport toy.mid.d\n",
        "mid/d.py": "import os\n",
        "extra.py": "",
    }
    for name, text in files.items():
        (pkg / name).write_text(text)
    graph = import_graph(tmp_path, "toy")
    assert graph["toy.low.b"] == {"toy.mid.c", "toy.low.a"}
    assert graph["toy.mid.c"] == {"toy.low.a", "toy.mid.d"}
    assert cycles(graph) == [["toy.low.a", "toy.low.b", "toy.low.a"]]
    layers = (Layer("low", "", {"root": ("toy",), "low": ("toy.low.*",)}),
              Layer("mid", "", {"c": ("toy.mid.*",), "d": ("toy.mid.d",)}))
    assert layer_violations(graph, layers) == [
        "toy.extra is in no layer: add it to LAYERS in test/test_layers.py",
        "toy.low.b imports toy.mid.c (layer mid above low)",
        "toy.mid.c imports toy.mid.d (peers in layer mid: c must not depend on d)",
    ]
