"""FK: regression values, and numpy, CasADi and Pinocchio agreeing to 1e-12."""

from __future__ import annotations

import math

import casadi as ca
import numpy as np
import pinocchio as pin
import pytest

from planner.symbolic import fk_casadi
from scenes.dynamics import TOOL_FRAME, build_model, gravity_torques
from scenes.kinematics import fk, frames, tool_down_rotation


def _report_fk(q: np.ndarray, a2: float, a3: float, d5: float, b: float, e: float):
    """The lab report's closed-form T_e^b, written out independently."""
    q1, q2, q3, q4, q5 = q
    c1, s1, c5, s5 = math.cos(q1), math.sin(q1), math.cos(q5), math.sin(q5)
    c234, s234 = math.cos(q2 + q3 + q4), math.sin(q2 + q3 + q4)
    reach = math.cos(q2) * a2 + math.cos(q2 + q3) * a3 + s234 * (d5 + e)
    z = b + math.sin(q2) * a2 + math.sin(q2 + q3) * a3 - c234 * (d5 + e)
    rotation = np.array(
        [
            [s1 * s5 + c1 * c5 * c234, c5 * s1 - c1 * c234 * s5, c1 * s234],
            [c5 * s1 * c234 - c1 * s5, -c1 * c5 - s1 * c234 * s5, s1 * s234],
            [c5 * s234, -s5 * s234, -c234],
        ]
    )
    return np.array([c1 * reach, s1 * reach, z]), rotation


def test_report_regression_value(robot):
    pose = fk(robot.with_tool(0.099), np.zeros(5))
    assert np.allclose(pose[:3, 3], [0.296, 0.0, -0.011], atol=1e-15)
    assert np.allclose(pose[:3, :3], np.diag([1.0, -1.0, -1.0]), atol=1e-15)


def test_home_pose(robot):
    pose = fk(robot, robot.q_home)
    position, rotation = _report_fk(robot.q_home, 0.147, 0.149, 0.030, 0.118, 0.089)
    assert np.allclose(pose[:3, 3], position, atol=1e-15)
    assert np.allclose(pose[:3, :3], rotation, atol=1e-15)
    assert np.allclose(pose[:3, 3], [0.305595, 0.0, 0.260306], atol=1e-6)


def _random_q(robot, count: int, seed: int) -> np.ndarray:
    rng = np.random.default_rng(seed)
    return rng.uniform(robot.lower - 0.5, robot.upper + 0.5, size=(count, robot.dof))


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_numpy_matches_report_formula(robot, seed):
    q = _random_q(robot, 50, seed)
    poses = fk(robot, q)
    for qi, pose in zip(q, poses, strict=True):
        position, rotation = _report_fk(qi, 0.147, 0.149, 0.030, 0.118, 0.089)
        assert np.abs(pose[:3, 3] - position).max() < 1e-12
        assert np.abs(pose[:3, :3] - rotation).max() < 1e-12


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_numpy_casadi_pinocchio_agree(robot, seed):
    q = _random_q(robot, 100, seed)
    numeric = fk(robot, q)
    symbolic = fk_casadi(robot)
    model = build_model(robot)
    data = model.createData()
    tool = model.getFrameId(TOOL_FRAME)
    all_frames = frames(robot, q)
    for qi, pose, chain in zip(q, numeric, all_frames, strict=True):
        assert np.abs(np.array(symbolic(qi)) - pose).max() < 1e-12
        pin.framesForwardKinematics(model, data, qi)
        assert np.abs(data.oMf[tool].homogeneous - pose).max() < 1e-12
        for k in range(1, robot.dof + 1):
            assert np.abs(data.oMi[k].homogeneous - chain[k]).max() < 1e-12
        assert np.abs(chain[-1] - pose).max() < 1e-15


def test_casadi_jacobian_matches_pinocchio(robot):
    q_sym = ca.SX.sym("q", robot.dof)
    position = fk_casadi(robot)(q_sym)[:3, 3]
    jacobian = ca.Function("J", [q_sym], [ca.jacobian(position, q_sym)])
    model = build_model(robot)
    data = model.createData()
    tool = model.getFrameId(TOOL_FRAME)
    for qi in _random_q(robot, 20, 7):
        pin.computeJointJacobians(model, data, qi)
        pin.framesForwardKinematics(model, data, qi)
        expected = pin.getFrameJacobian(model, data, tool, pin.LOCAL_WORLD_ALIGNED)[:3]
        assert np.abs(np.array(jacobian(qi)) - expected).max() < 1e-12


def test_batched_shapes(robot):
    q = np.zeros((2, 3, robot.dof))
    assert fk(robot, q).shape == (2, 3, 4, 4)
    assert frames(robot, q).shape == (2, 3, robot.dof + 2, 4, 4)
    with pytest.raises(ValueError, match="shape"):
        fk(robot, np.zeros(4))


def test_tool_down_yaw_is_q1_minus_q5(robot):
    # Pointing down (q2 + q3 + q4 = 0) the tool x axis has yaw q1 - q5.
    q = np.array([0.7, 0.9, -0.5, -0.4, 0.2])
    pose = fk(robot, q)
    assert np.allclose(pose[:3, :3], tool_down_rotation(0.5), atol=1e-15)


def test_gravity_torques(robot):
    model = build_model(robot)
    data = model.createData()
    # Arm stretched horizontally: the shoulder carries every mass beyond it.
    q = np.array([0.0, 0.0, 0.0, 0.0, 0.0])
    tau = gravity_torques(model, data, q)
    joints = robot.joints
    # (the wrist's centres of mass sit straight below the wrist there)
    lever = [0.0, joints[1].com_m[0], 0.147 + joints[2].com_m[0], 0.296, 0.296]
    expected = 9.81 * sum(j.mass_kg * x for j, x in zip(joints[1:], lever[1:], strict=True))
    assert tau[1] == pytest.approx(expected, rel=1e-6)
    assert abs(tau[0]) < 1e-12
    assert np.all(np.abs(tau) < robot.servo.stall_torque_nm)
