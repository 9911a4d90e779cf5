"""The dependency rules of the house: controller -> learning, controller -> drivers; learning imports neither
controller nor drivers, drivers never import controller or learning. Inside the controller: only the command line
(cli.py) imports the commands; the trajectory numerics and the motions start no process or thread and know neither
zenoh nor a driver backend. No test or benchmark reaches a private name of another module."""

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


def _reads_raw_configuration(path: Path) -> list[int]:
    """Lines where a module indexes the configuration (`config[...]`, `self.config[...]`) or reaches its raw
    tables (`config.get(...)`, `config.data`) instead of its typed settings (`config.settings`)."""
    def is_config(node) -> bool:
        return (isinstance(node, ast.Name) and node.id == "config") or (isinstance(node, ast.Attribute)
                                                                          and node.attr == "config")
    lines = []
    for node in ast.walk(ast.parse(path.read_text(), filename=str(path))):
        if isinstance(node, ast.Subscript) and is_config(node.value):
            lines.append(node.lineno)
        elif isinstance(node, ast.Attribute) and node.attr in ("get", "data") and is_config(node.value):
            lines.append(node.lineno)
    return sorted(set(lines))


# The configuration's own module, and `wmra config show`, which prints the raw values with their origins.
RAW_CONFIGURATION_READERS = {"controller/config.py", "controller/commands/config.py"}


def test_only_the_configuration_module_reads_the_raw_configuration():
    offenders = [f"{path.relative_to(ROOT)}:{line}"
                 for package in ("controller", "drivers", "learning")
                 for path in sorted((ROOT / package).rglob("*.py"))
                 if str(path.relative_to(ROOT)) not in RAW_CONFIGURATION_READERS
                 for line in _reads_raw_configuration(path)]
    assert not offenders, "read the typed settings (config.settings) instead: " + ", ".join(offenders)


def test_the_raw_configuration_check_sees_reads(tmp_path):
    probe = tmp_path / "probe.py"
    probe.write_text("a = config['control']\nb = self.config['x']['y']\nc = config.get('a.b')\nd = config.data\n"
                     "e = config.settings.control.rate_hz\nf = other['control']\n")
    assert _reads_raw_configuration(probe) == [1, 2, 3, 4]


def _private(name: str) -> bool:
    return name.startswith("_") and not (name.startswith("__") and name.endswith("__"))


# Private by their own modules' conventions but public by the standard library's: os._exit (a crash on purpose).
PUBLIC_UNDERSCORED = {"_exit"}


def private_reaches(path: Path) -> list[str]:
    """Where a file reaches a private name of another module or object: `x._name` with x not self or cls,
    `from m import _name`, and `setattr` / `getattr` / `monkeypatch.setattr` with a private attribute name."""
    tree = ast.parse(path.read_text(), filename=str(path))
    found = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Attribute) and _private(node.attr) and node.attr not in PUBLIC_UNDERSCORED:
            if not (isinstance(node.value, ast.Name) and node.value.id in ("self", "cls")):
                found.append(f"{node.lineno}: .{node.attr}")
        elif isinstance(node, ast.ImportFrom):
            found += [f"{node.lineno}: import {a.name}" for a in node.names if _private(a.name)]
        elif isinstance(node, ast.Call) and len(node.args) >= 2 and isinstance(node.args[1], ast.Constant) \
                and isinstance(node.args[1].value, str) and _private(node.args[1].value):
            func = node.func
            name = func.attr if isinstance(func, ast.Attribute) else getattr(func, "id", "")
            if name in ("setattr", "getattr", "delattr", "hasattr"):
                found.append(f"{node.lineno}: {name}(..., {node.args[1].value!r})")
    return sorted(found, key=lambda hit: int(hit.split(":")[0]))


# One test checks that a private name is refused: it must name one.
PRIVATE_ON_PURPOSE = {("tests/unit/test_sim_process.py", "._private")}


def test_no_test_or_benchmark_reaches_a_private_name():
    offenders = []
    for path in sorted((ROOT / "tests").rglob("*.py")):
        rel = str(path.relative_to(ROOT))
        offenders += [f"{rel}:{hit}" for hit in private_reaches(path)
                      if (rel, hit.split(": ", 1)[1]) not in PRIVATE_ON_PURPOSE]
    assert not offenders, "use the module's public interface: " + ", ".join(offenders)


def test_the_private_name_check_sees_reaches(tmp_path):
    probe = tmp_path / "probe.py"
    probe.write_text("a = driver._link\nb = self._own\nfrom m import _hidden, shown\n"
                     "monkeypatch.setattr(service, '_update', f)\nos._exit(0)\nc = x.__class__\n")
    assert private_reaches(probe) == ["1: ._link", "3: import _hidden", "4: setattr(..., '_update')"]
