"""The humanoid3d model built from DeepMimic's character and controller files matches the files."""

from __future__ import annotations

import json
from pathlib import Path

import mujoco
import numpy as np
import pytest

from sb3_tempo import get_character
from sb3_tempo.characters.deepmimic_builder import humanoid3d_files, read_deepmimic_model
from sb3_tempo.envs.servos import ServoMap
from sb3_tempo.motion.deepmimic import DeepMimicFormatError


@pytest.fixture(scope="module")
def files() -> tuple[dict, dict]:
    character, controller = humanoid3d_files()
    return json.loads(character.read_text()), json.loads(controller.read_text())


@pytest.fixture(scope="module")
def model() -> mujoco.MjModel:
    return get_character("humanoid3d").make_model()


def _id(model: mujoco.MjModel, kind: mujoco.mjtObj, name: str) -> int:
    index = mujoco.mj_name2id(model, kind, name)
    assert index >= 0, name
    return index


def test_bodies_and_masses_are_the_files(model, files) -> None:
    character, _ = files
    bodies = character["BodyDefs"]
    assert model.nbody == 1 + len(character["Skeleton"]["Joints"])  # the world and one body per joint
    for item in bodies:
        body = _id(model, mujoco.mjtObj.mjOBJ_BODY, item["Name"])
        assert model.body_mass[body] == pytest.approx(item["Mass"])
        geom = _id(model, mujoco.mjtObj.mjOBJ_GEOM, item["Name"])
        expected_type = {"sphere": mujoco.mjtGeom.mjGEOM_SPHERE, "capsule": mujoco.mjtGeom.mjGEOM_CAPSULE, "box": mujoco.mjtGeom.mjGEOM_BOX}
        assert model.geom_type[geom] == expected_type[item["Shape"]]
        assert model.geom_size[geom, 0] == pytest.approx(0.5 * item["Param0"])
    assert float(model.body_mass.sum()) == pytest.approx(sum(item["Mass"] for item in bodies))


def test_joints_limits_torques_and_gains_are_the_files(model, files) -> None:
    character, controller = files
    joints = {item["Name"]: item for item in character["Skeleton"]["Joints"]}
    gains = {item["Name"]: item for item in controller["PDControllers"]}
    spec = get_character("humanoid3d")
    spherical = [name for name, item in joints.items() if item["Type"] == "spherical"]
    revolute = [name for name, item in joints.items() if item["Type"] == "revolute"]
    assert spec.num_hinges == 3 * len(spherical) + len(revolute) == model.njnt - 1 == model.nu == 28
    assert model.jnt_type[0] == mujoco.mjtJoint.mjJNT_FREE
    for hinge in spec.hinge_names:
        joint_name, _, axis = hinge.rpartition("_") if hinge.rsplit("_", 1)[-1] in "xyz" else (hinge, "", "z")
        item = joints[joint_name]
        slot = "xyz".index(axis) if item["Type"] == "spherical" else 0
        joint = _id(model, mujoco.mjtObj.mjOBJ_JOINT, hinge)
        np.testing.assert_allclose(model.jnt_range[joint], [item[f"LimLow{slot}"], item[f"LimHigh{slot}"]])
        actuator = _id(model, mujoco.mjtObj.mjOBJ_ACTUATOR, hinge)
        assert model.actuator_trnid[actuator, 0] == joint
        np.testing.assert_allclose(model.actuator_forcerange[actuator], [-item["TorqueLim"], item["TorqueLim"]])
        kp, kd = -model.actuator_biasprm[actuator, 1], -model.actuator_biasprm[actuator, 2]
        assert kp == pytest.approx(gains[joint_name]["Kp"]) and kd == pytest.approx(kp / 10)
    assert spec.control_freq == controller["UpdateRate"] == read_deepmimic_model(*humanoid3d_files()).update_rate


def test_servo_controls_span_each_hinge_range(model) -> None:
    spec = get_character("humanoid3d")
    servos = ServoMap.from_model(model, spec)
    low, high = model.jnt_range[1:, 0], model.jnt_range[1:, 1]
    np.testing.assert_allclose(servos.action_to_hinge_pose(-np.ones(28)), low, atol=1e-9)
    np.testing.assert_allclose(servos.action_to_hinge_pose(np.ones(28)), high, atol=1e-9)


def test_an_identity_pose_stands_upright_facing_x(model) -> None:
    data = mujoco.MjData(model)
    mujoco.mj_forward(model, data)
    position = lambda name: data.xpos[_id(model, mujoco.mjtObj.mjOBJ_BODY, name)]  # noqa: E731
    assert position("neck")[2] > position("chest")[2] > position("root")[2] > position("left_knee")[2] > position("left_ankle")[2] > 0
    assert position("right_hip")[1] < 0 < position("left_hip")[1]  # +y is the character's left


def _broken(tmp_path: Path, edit) -> tuple[Path, Path]:
    character, controller = humanoid3d_files()
    data = json.loads(character.read_text())
    ctrl = json.loads(controller.read_text())
    edit(data, ctrl)
    (tmp_path / "character.txt").write_text(json.dumps(data))
    (tmp_path / "ctrl.txt").write_text(json.dumps(ctrl))
    return tmp_path / "character.txt", tmp_path / "ctrl.txt"


@pytest.mark.parametrize(
    ("edit", "message"),
    [
        (lambda c, k: c["Skeleton"]["Joints"][3].pop("LimLow2"), r"character\.txt: Skeleton\.Joints\[3\] \(right_hip\): missing field 'LimLow2'"),
        (lambda c, k: c["Skeleton"]["Joints"][4].update(LimLow0=0.5), r"character\.txt: Skeleton\.Joints\[4\] \(right_knee\): LimLow0, LimHigh0: expected low < high"),
        (lambda c, k: c["Skeleton"]["Joints"][1].update(TorqueLim="a lot"), r"character\.txt: Skeleton\.Joints\[1\] \(chest\): TorqueLim: expected a finite number"),
        (lambda c, k: c["BodyDefs"][5].update(Mass=0), r"character\.txt: BodyDefs\[5\]: Mass: expected a positive mass"),
        (lambda c, k: c["BodyDefs"][2].update(Shape="cone"), r"character\.txt: BodyDefs\[2\]: Shape: expected one of"),
        (lambda c, k: k.pop("UpdateRate"), r"ctrl\.txt: missing field 'UpdateRate'"),
        (lambda c, k: k["PDControllers"].pop(3), r"ctrl\.txt: PDControllers: no controller named 'right_hip'"),
    ],
)
def test_a_bad_file_names_the_file_and_the_field(tmp_path, edit, message) -> None:
    with pytest.raises(DeepMimicFormatError, match=message):
        read_deepmimic_model(*_broken(tmp_path, edit))
