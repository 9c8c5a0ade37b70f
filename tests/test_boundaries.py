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


def test_the_controller_is_handed_no_path_to_the_simulators_state() -> None:
    """What run_trial hands the controller (workcell.robot) has the interfaces' members only:
    reaching for the MuJoCo model and data or the arm's true pose fails; the members work."""
    import numpy as np

    from tightfit.robot.interfaces import Arm, Camera, Clock, Hand
    from tightfit.sim.workcell import Workcell, WorkcellConfig

    wc = Workcell(WorkcellConfig(peg="large_circle", seed=0))
    try:
        robot = wc.robot
        assert hasattr(wc.arm, "true_flange_pose") and hasattr(wc.hand, "model")  # the sim side has them
        for obj, interface in ((robot.arm, Arm), (robot.hand, Hand), (robot.camera, Camera), (robot.clock, Clock)):
            assert isinstance(obj, interface)
            for name in ("model", "data", "true_flange_pose", "true_params", "_wc", "workcell", "renderer"):
                with pytest.raises(AttributeError):
                    getattr(obj, name)
            assert vars(obj) == {}  # it holds nothing itself, and nothing can be hung on it
            with pytest.raises(AttributeError):
                obj.model = wc.model
        t0 = robot.clock.now()
        robot.hand.set_actuators(np.full(robot.hand.n_actuators, 0.2), 0.1)
        assert robot.clock.now() == pytest.approx(t0 + 0.1, abs=2e-3)  # the members still drive the sim
        assert np.allclose(robot.hand.commanded(), 0.2)
        assert robot.camera.latest_frame().depth_m.shape == (robot.camera.intrinsics.height,
                                                              robot.camera.intrinsics.width)
    finally:
        wc.close()
