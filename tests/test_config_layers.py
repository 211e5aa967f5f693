"""config/ is data: it imports no process and no driver, and no import cycle runs through it.

Each process wires a profile into its own objects (``daemon/setup.py``,
``learner/setup.py``; what they all build alike, ``wiring.py``); the schema states
the loop's and the simulation's defaults itself, so they are checked here against the
dataclasses they fill.
"""

from __future__ import annotations

import ast
import dataclasses
import json
import subprocess
import sys
from pathlib import Path

import numpy as np

from coachd.config.loader import resolve
from coachd.config.schema import Loop, Mujoco
from coachd.daemon.core import LoopConfig
from coachd.drivers.mujoco_sim import MujocoParams

PACKAGE = Path(__file__).resolve().parents[1] / "coachd"
# processes, drivers, and the wiring every process shares
ABOVE_CONFIG = ("daemon", "learner", "drivers", "launch", "tools", "wiring")


def module_name(file: Path) -> str:
    parts = file.relative_to(PACKAGE.parent).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def imported(file: Path) -> list[tuple[int, str]]:
    return imports_of(file.read_text(), module_name(file), file.name == "__init__.py")


def imports_of(source: str, module: str, is_package: bool = False) -> list[tuple[int, str]]:
    """Every module ``source`` imports (line, name), at any depth: in functions and
    ``if TYPE_CHECKING:`` blocks too; relative imports made absolute."""
    package = module.split(".") if is_package else module.split(".")[:-1]
    found = []
    for node in ast.walk(ast.parse(source)):
        if isinstance(node, ast.Import):
            found += [(node.lineno, a.name) for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            base = package[: len(package) - node.level + 1] if node.level else []
            name = ".".join([*base, *([node.module] if node.module else [])])
            found.append((node.lineno, name))
            found += [(node.lineno, f"{name}.{a.name}") for a in node.names]
    return found


def above_config(name: str) -> bool:
    return name.split(".")[:2] in [["coachd", p] for p in ABOVE_CONFIG]


def test_no_module_of_config_imports_a_process_or_a_driver():
    arrows = {  # one per import statement: its module (or, for "from coachd import x", x)
        f"{file.relative_to(PACKAGE.parent)}:{line}": name
        for file in sorted((PACKAGE / "config").rglob("*.py"))
        for line, name in reversed(imported(file))
        if above_config(name)
    }
    where = "daemon/setup.py, learner/setup.py or wiring.py"
    assert not arrows, f"config/ is data; wire it in {where}:\n" + (
        "\n".join(f"{where} imports {name}" for where, name in arrows.items())
    )


def test_the_learning_library_imports_no_process_or_driver():
    """learning/ is the library every process and benchmark runs (roll-out, cost, update):
    a run that needs the daemon's planning is handed it (``daemon/dry_run.py``)."""
    arrows = [
        f"{file.relative_to(PACKAGE.parent)}:{line} imports {name}"
        for file in sorted((PACKAGE / "learning").rglob("*.py"))
        for line, name in imported(file)
        if above_config(name)
    ]
    assert not arrows, "learning/ is below the processes:\n" + "\n".join(arrows)


def test_the_import_scan_sees_every_form_of_import():
    # the check above would pass vacuously if the scan missed a form of import
    source = (
        "import coachd.daemon.core\n"
        "from coachd.drivers import registry\n"
        "def f():\n    from coachd.learner.setup import learning_setup\n"
        "if True:\n    from ..tools import emulators\n"
        "from . import schema\n"
    )
    names = [name for _, name in imports_of(source, "coachd.config.probe")]
    assert [n for n in names if above_config(n)] == [
        "coachd.daemon.core",
        "coachd.drivers",
        "coachd.drivers.registry",
        "coachd.learner.setup",
        "coachd.learner.setup.learning_setup",
        "coachd.tools",
        "coachd.tools.emulators",
    ]
    assert "coachd.config.schema" in names
    assert not above_config("coachd.learning.coach")  # the library is below config/


def test_no_import_cycle_runs_through_config():
    """Between packages (coachd.config, coachd.daemon, …), counting imports in functions."""
    files = {module_name(f): f for f in PACKAGE.rglob("*.py")}

    def package(name: str) -> str:
        return ".".join(name.split(".")[:2])

    graph: dict[str, set[str]] = {}
    for name, file in files.items():
        for _, target in imported(file):
            if target in files and package(target) != package(name):
                graph.setdefault(package(name), set()).add(package(target))
    # everything config/ reaches; none of it may reach config/ again
    reached, todo = set(), list(graph.get("coachd.config", ()))
    while todo:
        p = todo.pop()
        if p not in reached:
            reached.add(p)
            todo += graph.get(p, ())
    assert "coachd.config" not in reached, f"a cycle through coachd.config: {sorted(reached)}"


def test_loading_and_checking_every_shipped_profile_loads_no_process_or_driver():
    # the transitive arrow: config/ → something below → a process or driver
    code = (
        "import json, sys\n"
        "from coachd.config.loader import load_profile, shipped_profiles\n"
        "for name in shipped_profiles(): load_profile(name)\n"
        f"above = {ABOVE_CONFIG!r}\n"
        "print(json.dumps(sorted(m for m in sys.modules\n"
        "    if m.startswith('coachd.') and m.split('.')[1] in above)))\n"
    )
    out = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, timeout=120, check=True
    )
    assert json.loads(out.stdout.splitlines()[-1]) == []


def defaults(cls: type) -> dict[str, object]:
    return {
        f.name: f.default for f in dataclasses.fields(cls) if f.default is not dataclasses.MISSING
    }


def test_the_schema_states_the_loops_defaults_of_loop_config():
    loop = defaults(LoopConfig)
    fields = {name: f.default for name, f in Loop.model_fields.items() if name != "rate"}
    assert fields.keys() <= loop.keys()  # daemon/setup.py passes each key to LoopConfig
    assert fields == {name: loop[name] for name in fields}


def test_the_schema_states_the_simulations_defaults_of_mujoco_params():
    sim = defaults(MujocoParams)
    fields = {name: f.default for name, f in Mujoco.model_fields.items() if name != "type"}
    assert fields == sim


def _modules_after(code: str) -> dict[str, list[str]]:
    """Run ``code`` in a fresh interpreter; it prints a JSON object of module lists."""
    out = subprocess.run(
        [sys.executable, "-c", "import json, sys\n" + code],
        capture_output=True,
        text=True,
        timeout=120,
        check=True,
    )
    return json.loads(out.stdout.splitlines()[-1])


HEAVY = ("mujoco", "pinocchio", "ruckig")


def test_the_recorders_and_a_clients_entry_modules_load_no_simulation_kinematics_or_ruckig():
    """A client learns its bus settings and sizes without the daemon's set-up (wiring.py)."""
    found = _modules_after(
        "import coachd.viz.main, coachd.tools.advice.keyboard\n"
        f"heavy = sorted(m for m in {HEAVY!r} if m in sys.modules)\n"
        # what each does before it opens the bus: the profile's settings and message sizes
        "from coachd.config.loader import load_profile\n"
        "from coachd.wiring import bus_config, profile_dims\n"
        "loaded = load_profile('sim')\n"
        "bus_config(loaded.profile), profile_dims(loaded)\n"
        "from coachd.learner.setup import learning_setup\n"
        "learning_setup(loaded)  # the recorder's and the teacher's set-up\n"
        "daemon = sorted(m for m in sys.modules if m == 'ruckig'\n"
        "    or m.split('.')[:2] in (['coachd', 'daemon'], ['coachd', 'drivers']))\n"
        "print(json.dumps({'heavy': heavy, 'daemon': daemon}))\n"
    )
    assert found == {"heavy": [], "daemon": []}


def test_the_wiring_every_process_shares_builds_what_the_daemon_builds():
    from coachd.daemon.setup import bus_dims, daemon_setup
    from coachd.wiring import profile_arm, profile_dims

    for name in ("sim", "sim-iiwa", "sim-ball-in-cup"):
        daemon = daemon_setup(name)
        arm = profile_arm(resolve(name))
        assert profile_dims(name) == bus_dims(daemon)
        assert arm.robot.name == daemon.robot.name and arm.space == daemon.space
        assert np.array_equal(arm.primitive.weights, daemon.primitive.weights)
        assert tuple(arm.home.tolist()) == daemon.initial_q
