"""The flight install's boundary: what ``companion --sysid N`` imports.

A companion computer installs the package without extras (numpy, scipy, osqp, pyyaml,
pymavlink). The daemon must never import the lab (``companion.lab``: swarm, sitl,
simulate, scenario, report), the emulator (``sim_vehicle``), nor what only the lab and
the tests install (cvxpy, matplotlib, mavsdk). (tests/integration/test_systemd_boot.py
runs such an install under systemd; this test is the quick check of the same rule.)
"""

import ast
import subprocess
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
FORBIDDEN = ("sim_vehicle", "cvxpy", "matplotlib", "mavsdk")
# The lab's reference MPC: needs the lab extra, imported by tests and benchmarks only.
LAB_ONLY = {"companion.control.mpc_cvxpy"}
# The CLI's lab subcommands import their tool when run, never on the daemon's path.
CLI_LAB_COMMANDS = {"_cmd_simulate", "_cmd_swarm", "_cmd_sitl", "_cmd_beacon"}


def flight_modules() -> list[str]:
    out = []
    for path in sorted((REPO / "companion").rglob("*.py")):
        rel = path.relative_to(REPO).with_suffix("")
        name = ".".join(rel.parts).removesuffix(".__init__")
        if name.startswith("companion.lab") or name in LAB_ONLY or name == "companion.__main__":
            continue
        out.append(name)
    return out


def is_forbidden(module: str) -> bool:
    top = module.split(".")[0]
    return top in FORBIDDEN or module == "companion.lab" or module.startswith("companion.lab.") or module in LAB_ONLY


def run_fresh(code: str) -> str:
    """Run ``code`` in a fresh interpreter at the repository; its standard output."""
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=REPO, timeout=120)
    assert r.returncode == 0, r.stderr
    return r.stdout


def test_the_daemon_and_everything_it_can_reach_import_no_lab_emulator_or_lab_dependency():
    """Import every flight module, build the CLI's parser and the MPC, in a fresh interpreter."""
    mods = flight_modules()
    assert {"companion.daemon", "companion.control_loop", "companion.control.mpc", "companion.cli"} <= set(mods)
    code = (
        "import importlib, sys\n"
        f"for m in {mods!r}:\n"
        "    importlib.import_module(m)\n"
        "import companion.cli\n"
        "companion.cli.build_parser()\n"
        "from companion.control.mpc import FastMpc\n"
        "from companion.control.settings import MpcSettings\n"
        "FastMpc(MpcSettings())  # its solver is imported when it is built\n"
        "print('\\n'.join(sorted(sys.modules)))\n"
    )
    loaded = run_fresh(code).split()
    assert "osqp" in loaded  # the check sees what it should: the daemon's solver is there
    assert [m for m in loaded if is_forbidden(m)] == []


def test_no_flight_module_imports_the_lab_even_inside_a_function():
    """The same rule on the source: a lazy import in a function would escape the check above."""
    bad = []
    for name in flight_modules():
        path = REPO / Path(*name.split(".")).with_suffix(".py")
        if not path.exists():
            path = REPO / Path(*name.split(".")) / "__init__.py"
        tree = ast.parse(path.read_text(), str(path))
        allowed = set()
        if name == "companion.cli":
            for node in tree.body:
                if isinstance(node, ast.FunctionDef) and node.name in CLI_LAB_COMMANDS:
                    allowed |= {id(n) for n in ast.walk(node)}
        for node in ast.walk(tree):
            if isinstance(node, ast.Import):
                targets = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom) and node.module:
                targets = [node.module] + [f"{node.module}.{a.name}" for a in node.names]
            else:
                continue
            if id(node) not in allowed and any(is_forbidden(t) for t in targets):
                bad.append(f"{path.relative_to(REPO)}:{node.lineno}: {ast.unparse(node)}")
    assert bad == []


def test_a_daemon_flying_position_setpoints_never_loads_the_trajectory_interface():
    """``make_controller`` imports the trajectory module only when that interface is asked for."""
    code = (
        "import sys\n"
        "import companion.daemon\n"
        "from companion.control.interfaces import make_controller\n"
        "from companion.control.model import AxisModel, VehicleModel\n"
        "from companion.control.settings import ControllerSettings, Mission\n"
        "args = (1, Mission(), VehicleModel(AxisModel(1.2, 1.2, 1.2), AxisModel(1.2, 1.2, 1.2)), ControllerSettings())\n"
        "make_controller('position', *args)\n"
        "assert 'companion.control.trajectory' not in sys.modules\n"
        "make_controller('trajectory', *args)\n"
        "assert 'companion.control.trajectory' in sys.modules\n"
    )
    run_fresh(code)
