"""The honesty rule: the controller and the tracker never see the simulator."""
from __future__ import annotations

import ast
import pathlib

import pytest

SRC = pathlib.Path(__file__).resolve().parents[1] / "src" / "tightfit"


def _imports(path: pathlib.Path, root: pathlib.Path = SRC.parent) -> list[str]:
    tree = ast.parse(path.read_text())
    names: list[str] = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            names += [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            if node.level:  # relative import: resolve against the package path
                pkg = path.relative_to(root).with_suffix("").parts[: -node.level]
                names.append(".".join(pkg + ((node.module,) if node.module else ())))
            else:
                names.append(node.module or "")
    return names


@pytest.mark.parametrize("package", ["control", "perception", "robot"])
def test_package_does_not_import_the_simulator(package: str) -> None:
    offenders = []
    for path in (SRC / package).rglob("*.py"):
        for name in _imports(path):
            if name == "tightfit.sim" or name.startswith("tightfit.sim.") or name == "mujoco" and package == "robot":
                offenders.append(f"{path.relative_to(SRC)} imports {name}")
    assert not offenders, "\n".join(offenders)


def test_checker_catches_a_sim_import(tmp_path: pathlib.Path) -> None:
    # The check above must be able to fail: feed it a file that imports the simulator.
    fake = tmp_path / "tightfit" / "control" / "probe.py"
    fake.parent.mkdir(parents=True)
    fake.write_text("from tightfit.sim import workcell\nfrom ..sim.objects import add_peg\nimport os\n")
    assert _imports(fake, root=tmp_path) == ["tightfit.sim", "tightfit.sim.objects", "os"]
