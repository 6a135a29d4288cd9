import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from mdssb import (
    continuous_quaternions,
    feature_matrix,
    lowpass,
    preprocess,
    resample_uniform,
    rotation_features,
    smooth,
    to_tooth_frame,
    validate_recording,
)


def recording(n=600, fs=100.0, twist=0.2, seed=0):
    rng = np.random.default_rng(seed)
    t = np.arange(n) / fs + rng.uniform(-0.002, 0.002, n)
    t[0], t[-1] = 0.0, (n - 1) / fs
    angle = twist * np.sin(2 * np.pi * 0.5 * t)
    q = Rotation.from_rotvec(np.column_stack([0 * t, 0 * t, angle])).as_quat(scalar_first=True)
    position = np.column_stack([0.01 * np.sin(t), 0 * t, 0 * t])
    force = np.tile([0.0, 0.0, 5.0], (n, 1))
    torque = np.column_stack([0 * t, 0 * t, -10 * angle])
    return t, position, q, force, torque


def test_twist_about_z_shows_in_rz_only():
    t, p, q, f, tau = recording()
    x = preprocess(t, p, q, f, tau)
    assert x.shape == (600, 3)
    assert np.abs(x[:, 2]).max() > 0.15
    assert np.abs(x[:, :2]).max() < 1e-9


def test_tooth_frame_moves_the_twist_axis():
    t, p, q, f, tau = recording()
    # The same motion seen from a sensor whose axes are rotated: the tooth frame undoes it.
    frame = Rotation.from_euler("xyz", [40, -20, 70], degrees=True)
    origin = np.array([0.02, -0.01, 0.05])
    sensor_q = (frame * Rotation.from_quat(q, scalar_first=True)).as_quat(scalar_first=True)
    sensor_p = frame.apply(p) + origin
    tf = {"position": origin.tolist(), "quaternion": frame.as_quat(scalar_first=True).tolist()}
    raw = preprocess(t, sensor_p, sensor_q)
    local = preprocess(t, sensor_p, sensor_q, tooth_frame=tf)
    expected = preprocess(t, p, q)
    assert np.abs(raw[:, :2]).max() > 0.01
    np.testing.assert_allclose(local, expected, atol=1e-9)
    pos = preprocess(t, sensor_p, sensor_q, tooth_frame=tf, channels=["px", "py", "pz"])
    np.testing.assert_allclose(pos, preprocess(t, p, q, channels=["px", "py", "pz"]), atol=1e-9)


def test_wrench_is_moved_into_the_tooth_frame_about_its_origin():
    t, p, q, f, tau = recording(n=50)
    frame = Rotation.from_euler("z", 90, degrees=True)
    origin = np.array([0.1, 0.0, 0.0])
    sensor_f = frame.apply(f)
    sensor_tau = frame.apply(tau) + np.cross(origin, sensor_f)
    rec = validate_recording(t, p, q, sensor_f, sensor_tau)
    tf = {"position": origin, "quaternion": frame.as_quat(scalar_first=True)}
    local = to_tooth_frame(rec, tf)
    np.testing.assert_allclose(local.force, f, atol=1e-12)
    np.testing.assert_allclose(local.torque, tau, atol=1e-12)


def test_quaternion_sign_flips_change_nothing():
    t, p, q, f, tau = recording()
    flipped = q.copy()
    flipped[::7] *= -1
    c = continuous_quaternions(flipped)
    assert (np.einsum("ij,ij->i", c[1:], c[:-1]) > 0).all()
    np.testing.assert_allclose(preprocess(t, p, flipped), preprocess(t, p, q), atol=1e-12)


def test_resampling_lands_on_a_uniform_grid():
    t, p, q, f, tau = recording(n=301)
    rec, first = resample_uniform(validate_recording(t, p, q, f, tau), 100.0)
    assert first == 0
    np.testing.assert_allclose(np.diff(rec.t), 0.01, atol=1e-12)
    assert rec.t[0] == t[0] and rec.t[-1] <= t[-1] + 1e-9
    np.testing.assert_allclose(np.linalg.norm(rec.quaternion, axis=1), 1.0)
    later, first = resample_uniform(validate_recording(t[100:], p[100:], q[100:]), 100.0, start=0.0)
    assert first == int(np.ceil(t[100] * 100 - 1e-6))


def test_rotation_features_are_relative_to_the_first_sample():
    r = Rotation.from_rotvec([[0, 0, 0.3], [0, 0, 0.5]])
    x = rotation_features(r.as_quat(scalar_first=True))
    np.testing.assert_allclose(x, [[0, 0, 0], [0, 0, 0.2]], atol=1e-12)


def test_lowpass_removes_fast_motion_and_keeps_slow():
    t = np.arange(2000) / 100
    slow, fast = np.sin(2 * np.pi * 0.3 * t), 0.5 * np.sin(2 * np.pi * 8 * t)
    y = lowpass((slow + fast)[:, None])[:, 0]
    assert np.abs(y[200:-200] - slow[200:-200]).max() < 0.02
    assert lowpass(np.ones((1, 3))).shape == (1, 3)
    assert lowpass(np.ones((5, 3))).shape == (5, 3)


def test_smooth_handles_short_signals():
    assert smooth(np.arange(3.0)[:, None]).shape == (3, 1)
    np.testing.assert_allclose(smooth(np.arange(50.0)[:, None])[:, 0], np.arange(50.0), atol=1e-9)


def test_channel_selection_and_missing_wrench():
    t, p, q, f, tau = recording()
    x = preprocess(t, p, q, f, tau, channels=["rz", "fz", "tz"])
    assert x.shape == (600, 3)
    np.testing.assert_allclose(x[100:-100, 1], 5.0, atol=1e-6)
    with pytest.raises(ValueError, match="force"):
        preprocess(t, p, q, channels=["fz"])
    with pytest.raises(ValueError, match="channels"):
        preprocess(t, p, q, channels=["qq"])


def test_recording_object_or_mapping_can_be_passed_alone():
    t, p, q, f, tau = recording()
    body = {"samples": {"t": t, "position": p, "quaternion": q, "force": f, "torque": tau}}
    np.testing.assert_allclose(preprocess(body), preprocess(t, p, q, f, tau))


@pytest.mark.parametrize(
    ("mutate", "message"),
    [
        (lambda r: r.update(t=[]), "no samples"),
        (lambda r: r["position"].__setitem__((3, 1), np.nan), r"position: sample 3 is not finite"),
        (lambda r: r["force"].__setitem__((4, 0), np.inf), r"force: sample 4"),
        (lambda r: r["t"].__setitem__(10, r["t"][9]),
         r"strictly increasing; t\[10\]=0\.09\d* follows t\[9\]=0\.09\d*$"),  # plain numbers
        (lambda r: r.update(t=r["t"][::-1].copy()), "strictly increasing"),
        (lambda r: r.update(t=r["t"] * 1000), "milliseconds"),
        (lambda r: r["quaternion"].__setitem__(5, 0.0), "quaternion: sample 5 has norm 0"),
        (lambda r: r["quaternion"].__setitem__(7, [1e200, 0, 0, 0]),
         "quaternion: sample 7 has norm inf"),
        (lambda r: r.update(quaternion=r["quaternion"][:, :3]), r"quaternion: expected shape"),
        (lambda r: r.update(position=r["position"][:-1]), "position: has 599 rows"),
        (lambda r: r.update(torque=[["a", "b", "c"]] * 600), "torque: must be numbers"),
        (lambda r: r.update(t=np.zeros((600, 2))), "t: expected a 1-D"),
    ],
)
def test_bad_input_is_a_clear_value_error(mutate, message):
    t, p, q, f, tau = recording()
    r = {"t": t.copy(), "position": p.copy(), "quaternion": q.copy(), "force": f.copy(),
         "torque": tau.copy()}
    mutate(r)
    with pytest.raises(ValueError, match=message):
        preprocess(r["t"], r["position"], r["quaternion"], r["force"], r["torque"])


def test_bad_tooth_frame_and_filter_settings():
    t, p, q, f, tau = recording()
    with pytest.raises(ValueError, match="tooth_frame"):
        preprocess(t, p, q, tooth_frame={"position": [0, 0]})
    with pytest.raises(ValueError, match="cutoff"):
        preprocess(t, p, q, cutoff=80)
    with pytest.raises(ValueError, match="savgol_order"):
        preprocess(t, p, q, savgol_window=5, savgol_order=5)


def test_single_sample_is_accepted():
    x = preprocess([0.0], [[0, 0, 0]], [[1, 0, 0, 0]])
    assert x.shape == (1, 3)


def test_slerp_matches_scipy():
    from scipy.spatial.transform import Slerp

    from mdssb._preprocess import slerp

    rng = np.random.default_rng(3)
    t = np.cumsum(rng.uniform(0.005, 0.015, 200))
    rotations = Rotation.from_rotvec(np.cumsum(rng.normal(0, 0.05, (200, 3)), axis=0))
    at = np.sort(rng.uniform(t[0], t[-1], 500))
    ours = Rotation.from_quat(slerp(t, rotations.as_quat(scalar_first=True), at),
                              scalar_first=True)
    theirs = Slerp(t, rotations)(at)
    assert (ours.inv() * theirs).magnitude().max() < 1e-12


def test_tooth_frame_with_or_without_composing_orientations_gives_the_same_features():
    t, p, q, f, tau = recording()
    frame = Rotation.from_euler("xyz", [10, 50, -30], degrees=True)
    sensor_q = (frame * Rotation.from_quat(q, scalar_first=True)).as_quat(scalar_first=True)
    tf = {"position": [0, 0, 0], "quaternion": frame.as_quat(scalar_first=True)}
    rec = validate_recording(t, p, sensor_q)
    full = feature_matrix(to_tooth_frame(rec, tf, orientation=True))
    lazy = feature_matrix(to_tooth_frame(rec, tf, orientation=False))
    np.testing.assert_allclose(full, lazy, atol=1e-12)


@pytest.mark.parametrize("with_frame", [False, True])
def test_preprocess_equals_its_steps_one_by_one(with_frame):
    t, p, q, f, tau = recording(n=900, seed=5)
    q = (Rotation.from_rotvec(np.random.default_rng(1).normal(0, 0.3, 3))
         * Rotation.from_quat(q, scalar_first=True)).as_quat(scalar_first=True)
    tf = {"position": [0.01, 0.02, 0.0],
          "quaternion": Rotation.from_euler("xz", [30, 80], degrees=True).as_quat(
              scalar_first=True)} if with_frame else None
    channels = ["rx", "ry", "rz", "px", "fz", "ty"]
    rec = validate_recording(t, p, q, f, tau)
    if tf is not None:
        rec = to_tooth_frame(rec, tf)
    rec = type(rec)(rec.t, rec.position, continuous_quaternions(rec.quaternion), rec.force,
                    rec.torque)
    resampled, _ = resample_uniform(rec)
    steps = smooth(lowpass(feature_matrix(resampled, channels)))
    np.testing.assert_allclose(preprocess(t, p, q, f, tau, tooth_frame=tf, channels=channels),
                               steps, atol=1e-10)


@pytest.mark.parametrize(("n", "window", "order"), [(600, 31, 3), (40, 31, 3), (31, 31, 2),
                                                    (8, 31, 3), (500, 11, 4)])
def test_smooth_equals_scipy_savgol_interp(n, window, order):
    from scipy.signal import savgol_filter

    x = np.random.default_rng(n).normal(size=(n, 3)).cumsum(axis=0)
    w = min(window, n if n % 2 else n - 1)
    np.testing.assert_allclose(smooth(x, window, order),
                               savgol_filter(x, w, order, axis=0, mode="interp"), atol=1e-10)


def test_preprocess_many_equals_one_at_a_time():
    from mdssb import preprocess_many, synthetic

    library = synthetic.library(5, seed=8)
    single = [preprocess(e) for e in library]
    t, p, q, f, tau = recording(n=1)
    one = {"t": t, "position": p, "quaternion": q, "force": f, "torque": tau}
    many = preprocess_many([*library, one], channels=["rx", "ry", "rz"])
    for a, b in zip(many, [*single, preprocess(one)], strict=True):
        np.testing.assert_allclose(a, b, rtol=0, atol=1e-12)
    bad = dict(one, position=[[np.nan, 0, 0]])
    with pytest.raises(ValueError, match=r"recordings\[1\]: position: sample 0"):
        preprocess_many([one, bad])
    assert preprocess_many([]) == []


def test_recordings_of_one_length_are_filtered_together_to_the_same_numbers():
    from mdssb import preprocess_many, synthetic

    # Three recordings of the same length (filtered side by side) and one longer one.
    same = [synthetic.extraction(code, seed=s, duration_s=20.0) for code, s in
            ((11, 1), (16, 2), (33, 3))]
    other = synthetic.extraction(21, seed=4, duration_s=30.0)
    channels = ["rx", "ry", "rz", "fx", "tz"]
    many = preprocess_many([*same, other], channels=channels)
    assert len({len(f) for f in many[:3]}) == 1 and len(many[3]) != len(many[0])
    for e, features in zip([*same, other], many, strict=True):
        alone = preprocess(e, channels=channels)
        assert features.flags.c_contiguous and features.shape == alone.shape
        # Filtered side by side, the blocks go through array operations of other shapes
        # than alone, which may take other SIMD paths, so the last bits can differ: up to
        # 1e-17, 2e-16 of the channel's peak, on a machine of this kind. 1e-12 of each
        # channel's peak (channels differ in unit and scale) leaves that rounding a margin
        # of thousands, while a real error (a block filtered with its neighbour's samples,
        # another cutoff or window) moves features by far more than 1e-9 of their peak.
        for c, peak in enumerate(np.abs(alone).max(axis=0)):
            np.testing.assert_allclose(features[:, c], alone[:, c], rtol=0,
                                       atol=1e-12 * peak, err_msg=channels[c])
