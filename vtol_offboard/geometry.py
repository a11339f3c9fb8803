"""Rotation and quaternion algebra in the paper's conventions, and the bridge to MAVLink's.

The paper (Roberts & Tayebi, section II-A) writes the attitude as the unit quaternion
Q = (eta, q) describing the rotation from the inertial frame I to the body frame B, with the
rotation matrix R(eta, q) of eq. (3) mapping *inertial to body*: x_B = R x_I.
MAVLink, PX4 and ArduPilot store the same four numbers [w, x, y, z] but read them as the
rotation *body to NED*: x_NED = R_mav x_FRD.  The one trap is therefore R_paper = R_mav^T
(see ``docs/frames.md``); the frames themselves coincide (I = local NED, B = FRD).

Everything here is numpy and allocation-happy: it is the readable reference.  The controller's
hot path (``controller.py``) re-states the same arithmetic in plain floats and is tested equal.
"""
from __future__ import annotations

import numpy as np

E3 = np.array([0.0, 0.0, 1.0])


def skew(u) -> np.ndarray:
    """S(u) of eq. (4): the matrix with S(u) x = u x x."""
    u1, u2, u3 = u
    return np.array([[0.0, -u3, u2], [u3, 0.0, -u1], [-u2, u1, 0.0]])


def quat_multiply(Q, P) -> np.ndarray:
    """Quaternion product Q (.) P of eq. (5); quaternions as (eta, q1, q2, q3)."""
    eta, q = Q[0], np.asarray(Q[1:], dtype=float)
    p0, p = P[0], np.asarray(P[1:], dtype=float)
    return np.concatenate(([p0 * eta - q @ p], eta * p + p0 * q + np.cross(q, p)))


def quat_inverse(Q) -> np.ndarray:
    """Unit-quaternion inverse (eta, -q) (section II-A)."""
    return np.array([Q[0], -Q[1], -Q[2], -Q[3]], dtype=float)


def rotation_paper(eta: float, q) -> np.ndarray:
    """R(eta, q) = I + 2 S(q)^2 - 2 eta S(q), eq. (3): maps inertial (NED) to body (FRD)."""
    Sq = skew(q)
    return np.eye(3) + 2.0 * Sq @ Sq - 2.0 * eta * Sq


def rotation_mavlink(quat_wxyz) -> np.ndarray:
    """MAVLink's body-to-NED matrix for the quaternion [w, x, y, z]: R_mav = R_paper^T."""
    w, x, y, z = quat_wxyz
    Sq = skew((x, y, z))
    return np.eye(3) + 2.0 * Sq @ Sq + 2.0 * w * Sq


def quat_kinematics_matrix(eta: float, q) -> np.ndarray:
    """The 4x3 matrix of eq. (6)/(11): Q_dot = 1/2 [-q^T; eta I + S(q)] omega."""
    q = np.asarray(q, dtype=float)
    return 0.5 * np.vstack((-q[None, :], eta * np.eye(3) + skew(q)))


def body_rate_from_quat_derivative(Q, Q_dot) -> np.ndarray:
    """Invert eq. (6): omega = 2 (eta q_dot - eta_dot q - S(q) q_dot), body frame, rad/s."""
    eta, q = Q[0], np.asarray(Q[1:], dtype=float)
    eta_dot, q_dot = Q_dot[0], np.asarray(Q_dot[1:], dtype=float)
    return 2.0 * (eta * q_dot - eta_dot * q - np.cross(q, q_dot))


def quat_from_rotation_paper(R) -> np.ndarray:
    """The unit quaternion (eta >= 0) whose eq.-(3) matrix is R (inertial to body)."""
    # R_paper = R_mav^T, and R_mav is the usual body-to-world matrix of [w, x, y, z].
    return quat_from_rotation_mavlink(np.asarray(R).T)


def quat_from_rotation_mavlink(R) -> np.ndarray:
    """[w, x, y, z] (w >= 0) of a body-to-NED rotation matrix (Shepperd's method)."""
    R = np.asarray(R, dtype=float)
    tr = np.trace(R)
    cands = [tr, R[0, 0], R[1, 1], R[2, 2]]
    i = int(np.argmax(cands))
    if i == 0:
        w = 0.5 * np.sqrt(1.0 + tr)
        x = (R[2, 1] - R[1, 2]) / (4 * w)
        y = (R[0, 2] - R[2, 0]) / (4 * w)
        z = (R[1, 0] - R[0, 1]) / (4 * w)
    elif i == 1:
        x = 0.5 * np.sqrt(1.0 + 2 * R[0, 0] - tr)
        w = (R[2, 1] - R[1, 2]) / (4 * x)
        y = (R[0, 1] + R[1, 0]) / (4 * x)
        z = (R[0, 2] + R[2, 0]) / (4 * x)
    elif i == 2:
        y = 0.5 * np.sqrt(1.0 + 2 * R[1, 1] - tr)
        w = (R[0, 2] - R[2, 0]) / (4 * y)
        x = (R[0, 1] + R[1, 0]) / (4 * y)
        z = (R[1, 2] + R[2, 1]) / (4 * y)
    else:
        z = 0.5 * np.sqrt(1.0 + 2 * R[2, 2] - tr)
        w = (R[1, 0] - R[0, 1]) / (4 * z)
        x = (R[0, 2] + R[2, 0]) / (4 * z)
        y = (R[1, 2] + R[2, 1]) / (4 * z)
    Q = np.array([w, x, y, z])
    return Q if w >= 0 else -Q


def quat_from_euler(roll: float, pitch: float, yaw: float) -> np.ndarray:
    """[w, x, y, z] of the aerospace ZYX Euler angles (rad), as MAVLink's ATTITUDE reports them."""
    cr, sr = np.cos(roll / 2), np.sin(roll / 2)
    cp, sp = np.cos(pitch / 2), np.sin(pitch / 2)
    cy, sy = np.cos(yaw / 2), np.sin(yaw / 2)
    return np.array([
        cr * cp * cy + sr * sp * sy,
        sr * cp * cy - cr * sp * sy,
        cr * sp * cy + sr * cp * sy,
        cr * cp * sy - sr * sp * cy,
    ])


def euler_from_quat(quat_wxyz) -> tuple[float, float, float]:
    """Aerospace ZYX (roll, pitch, yaw) in rad of a MAVLink [w, x, y, z] quaternion."""
    w, x, y, z = quat_wxyz
    roll = np.arctan2(2 * (w * x + y * z), 1 - 2 * (x * x + y * y))
    pitch = np.arcsin(np.clip(2 * (w * y - z * x), -1.0, 1.0))
    yaw = np.arctan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))
    return float(roll), float(pitch), float(yaw)


def tilt_angle(quat_wxyz) -> float:
    """Angle (rad) between body z (down) and NED down: 0 level, pi upside down."""
    w, x, y, z = quat_wxyz
    c = 1.0 - 2.0 * (x * x + y * y)  # (R_mav e3) . e3
    return float(np.arccos(np.clip(c, -1.0, 1.0)))


def attitude_error_angle(Q_a, Q_b) -> float:
    """Rotation angle (rad, 0..pi) between two attitudes given as unit quaternions."""
    d = abs(float(np.dot(np.asarray(Q_a, float), np.asarray(Q_b, float))))
    return 2.0 * float(np.arccos(min(1.0, d)))
