"""The dependency rules of the house: controller -> learning, controller -> drivers; learning imports neither
controller nor drivers, drivers never import controller or learning. Inside the controller: only the command line
(cli.py) imports the commands; the trajectory numerics and the motions start no process or thread and know neither
zenoh nor a driver backend."""

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
FORBIDDEN = {"learning": {"controller", "drivers"}, "drivers": {"controller", "learning"}}


def imported_modules(path: Path) -> set[str]:
    tree = ast.parse(path.read_text(), filename=str(path))
    names = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            names.update(alias.name for alias in node.names)
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            names.add(node.module)
    return names


def imported_top_levels(path: Path) -> set[str]:
    return {name.split(".")[0] for name in imported_modules(path)}


def _under(name: str, prefixes: tuple[str, ...]) -> bool:
    return any(name == p or name.startswith(p + ".") for p in prefixes)


@pytest.mark.parametrize("package", sorted(FORBIDDEN))
def test_package_respects_the_dependency_rule(package):
    files = sorted((ROOT / package).rglob("*.py"))
    assert files, f"no sources found under {package}/"
    offenders = []
    for path in files:
        bad = imported_top_levels(path) & FORBIDDEN[package]
        if bad:
            offenders.append(f"{path.relative_to(ROOT)} imports {', '.join(sorted(bad))}")
    assert not offenders, "\n".join(offenders)


def test_checker_sees_imports(tmp_path):
    probe = tmp_path / "probe.py"
    probe.write_text("import drivers.jaco\nfrom controller.config import load_config\nfrom . import x\n")
    assert imported_top_levels(probe) == {"drivers", "controller"}


def test_only_the_command_line_imports_the_commands():
    commands = ROOT / "controller" / "commands"
    offenders = [f"{path.relative_to(ROOT)} imports {name}"
                 for path in sorted(ROOT.glob("*/**/*.py"))
                 if not path.is_relative_to(ROOT / "tests") and not path.is_relative_to(commands)
                 and ".venv" not in path.parts and path != ROOT / "controller" / "cli.py"
                 for name in sorted(imported_modules(path)) if _under(name, ("controller.commands",))]
    assert not offenders, "\n".join(offenders)


# Processes, threads, zenoh, the service's API and the driver backends: what pure motion code never needs.
NOT_IN_MOTION_CODE = ("multiprocessing", "concurrent", "threading", "subprocess", "zenoh", "controller.api.session",
                      "controller.service", "controller.planning", "drivers.sim", "drivers.kinova", "drivers.registry")


@pytest.mark.parametrize("module", ["controller/trajectory.py", *sorted(
    str(p.relative_to(ROOT)) for p in (ROOT / "controller" / "motions").glob("*.py"))])
def test_trajectory_and_motions_import_no_process_zenoh_or_driver_backend(module):
    bad = sorted(name for name in imported_modules(ROOT / module) if _under(name, NOT_IN_MOTION_CODE))
    assert not bad, f"{module} imports {', '.join(bad)}"
