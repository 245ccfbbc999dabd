import numpy as np

from golden.model.frames import R_to_quat, euler_to_R, quat_to_R, rotvec_to_R


def _Rx(a):
    c, s = np.cos(a), np.sin(a)
    return np.array([[1, 0, 0], [0, c, -s], [0, s, c]])


def _Ry(a):
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]])


def _Rz(a):
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])


def test_euler_is_rz_ry_rx():
    rng = np.random.default_rng(0)
    for thx, thy, thz in rng.uniform(-3, 3, (20, 3)):
        assert np.allclose(euler_to_R(thx, thy, thz), _Rz(thz) @ _Ry(thy) @ _Rx(thx))


def test_quaternion_round_trip_and_hamilton():
    rng = np.random.default_rng(1)
    v = rng.normal(size=(50, 3))
    R = rotvec_to_R(v)
    assert np.allclose(quat_to_R(R_to_quat(R)), R)
    # Hamilton: a rotation by angle a about z is (cos a/2, 0, 0, sin a/2).
    a = 0.7
    assert np.allclose(quat_to_R([np.cos(a / 2), 0, 0, np.sin(a / 2)]), _Rz(a))
    assert np.allclose(np.einsum("nij,nkj->nik", R, R), np.eye(3))
