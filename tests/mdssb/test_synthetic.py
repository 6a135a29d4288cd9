"""Tests of the synthetic extraction generator (mdssb.synthetic)."""

from __future__ import annotations

import json
from collections import Counter

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from mdssb.synthetic import (
    MOTIONS,
    Extraction,
    extraction,
    library,
    local_rotation,
    student_session,
)
from mdssb.teeth import GROUPS, tooth

TWIST = (MOTIONS.index("twist+"), MOTIONS.index("twist-"))
ROCK = (MOTIONS.index("rock+"), MOTIONS.index("rock-"))
REST = MOTIONS.index("rest")


@pytest.fixture(scope="module")
def paper_library() -> list[Extraction]:
    return library(110, seed=0)


def _energy_share(ext: Extraction) -> np.ndarray:
    r = local_rotation(ext)
    energy = (r**2).sum(axis=0)
    return energy / energy.sum()


def _tooth_local(ext: Extraction):
    """The consumer's view: pose and wrench moved into the tooth frame with scipy."""
    origin = np.asarray(ext.tooth_frame["position"])
    frame = Rotation.from_quat(ext.tooth_frame["quaternion"], scalar_first=True)
    inverse = frame.inv()
    orientation = inverse * Rotation.from_quat(ext.quaternion, scalar_first=True)
    position = inverse.apply(ext.position - origin)
    force = inverse.apply(ext.force)
    torque = inverse.apply(ext.torque - np.cross(origin, ext.force))
    return orientation, position, force, torque


def _rotation_since_start(orientation: Rotation) -> np.ndarray:
    return (orientation * orientation[0].inv()).as_rotvec()


# ------------------------------------------------------------------- reproducibility


def test_same_seed_same_recording_and_seeds_differ():
    a, b = extraction(11, seed=3), extraction(11, seed=3)
    for name in ("t", "position", "quaternion", "force", "torque", "truth"):
        np.testing.assert_array_equal(getattr(a, name), getattr(b, name))
    assert a.tooth_frame == b.tooth_frame
    c = extraction(11, seed=4, duration_s=a.duration_s + 0.01)
    assert len(c.t) == len(a.t)
    assert a.tooth_frame != c.tooth_frame
    assert np.abs(local_rotation(a) - local_rotation(c)).max() > 0.05
    assert not np.array_equal(a.truth, c.truth)


def test_library_is_deterministic_for_a_seed():
    first, again, other = library(6, seed=5), library(6, seed=5), library(6, seed=6)
    assert [e.tooth for e in first] == [e.tooth for e in again]
    for x, y in zip(first, again, strict=True):
        np.testing.assert_array_equal(x.quaternion, y.quaternion)
    assert [e.tooth_frame for e in first] != [e.tooth_frame for e in other]


def test_noise_free_recording_has_the_same_motion():
    noisy, clean = extraction(24, seed=2), extraction(24, seed=2, noise=False)
    assert len(noisy.t) == len(clean.t)
    # Only timestamp jitter separates them: the truth agrees but for boundary samples.
    assert np.mean(noisy.truth == clean.truth) > 0.99
    np.testing.assert_allclose(local_rotation(noisy), local_rotation(clean), atol=5e-3)
    np.testing.assert_allclose(clean.t, np.arange(len(clean.t)) / 100.0)


# ------------------------------------------------------------------------ raw format


@pytest.mark.parametrize("code", [11, 23, 45, 36, 54])
def test_shapes_dtypes_and_timing(code):
    ext = extraction(code, seed=1)
    n = len(ext.t)
    assert ext.tooth == tooth(code).fdi and ext.group == tooth(code).group
    assert ext.t.shape == (n,) and n > 100
    for name, width in (("position", 3), ("quaternion", 4), ("force", 3), ("torque", 3)):
        value = getattr(ext, name)
        assert value.shape == (n, width), name
        assert value.dtype == np.float64, name
        assert np.all(np.isfinite(value)), name
    assert ext.t.dtype == np.float64 and np.all(np.diff(ext.t) > 0)
    assert ext.truth.shape == (n,) and np.issubdtype(ext.truth.dtype, np.integer)
    step = np.diff(ext.t)
    assert abs(np.median(step) - 0.01) < 1e-4 and step.std() > 0  # 100 Hz with jitter
    assert 20.0 <= ext.duration_s <= 90.0
    assert local_rotation(ext).shape == (n, 3)
    assert len(ext.tooth_frame["position"]) == 3 and len(ext.tooth_frame["quaternion"]) == 4


def test_durations_vary_around_a_minute(paper_library):
    durations = np.array([e.duration_s for e in paper_library])
    assert durations.min() >= 20.0 and durations.max() <= 90.0
    assert 45.0 < durations.mean() < 75.0 and durations.std() > 5.0


def test_quaternions_are_unit_and_flip_sign_only_with_noise():
    noisy, clean = extraction(13, seed=0), extraction(13, seed=0, noise=False)
    for ext in (noisy, clean):
        np.testing.assert_allclose(np.linalg.norm(ext.quaternion, axis=1), 1.0, atol=1e-12)
    def flips(q):
        return int(np.sum(np.einsum("ij,ij->i", q[1:], q[:-1]) < 0))
    assert flips(noisy.quaternion) > 0
    assert flips(clean.quaternion) == 0


def test_tooth_frame_is_a_random_pose_not_aligned_with_the_sensor(paper_library):
    frames = [Rotation.from_quat(e.tooth_frame["quaternion"], scalar_first=True)
              for e in paper_library[:10]]
    angles = [f.magnitude() for f in frames]
    assert min(angles) > 0.05 and len({round(a, 6) for a in angles}) == 10
    offsets = [np.linalg.norm(e.tooth_frame["position"]) for e in paper_library[:10]]
    assert all(0.01 < d < 0.1 for d in offsets)


def test_recording_is_smooth():
    ext = extraction(14, seed=8, noise=False)
    r = local_rotation(ext)
    velocity = np.diff(r, axis=0) * 100.0
    assert np.abs(velocity).max() < 1.0  # rad/s: no jumps
    accel = np.diff(velocity, axis=0) * 100.0
    assert np.abs(accel).max() < 5.0  # rad/s^2: no kinks


# ------------------------------------------------------------- Table I (ground truth)


@pytest.mark.parametrize("seed", range(3))
def test_incisors_twist_molars_rock_canines_and_premolars_both(seed):
    for code in (11, 12, 21, 31, 42):
        assert _energy_share(extraction(code, seed=seed))[2] > 0.9, code
    for code in (16, 26, 36, 47):
        assert _energy_share(extraction(code, seed=seed))[0] > 0.9, code
    for code in (13, 23, 33, 14, 24, 35, 45):
        share = _energy_share(extraction(code, seed=seed))
        assert share[0] > 0.2 and share[2] > 0.2, (code, share)


@pytest.mark.parametrize("code", [11, 13, 25, 46])
def test_amplitude_grows_as_the_tooth_loosens(code):
    for seed in range(3):
        ext = extraction(code, seed=seed, noise=False)
        magnitude = np.linalg.norm(local_rotation(ext), axis=1)
        half = len(magnitude) // 2
        assert magnitude[half:].max() > magnitude[:half].max()
        assert 0.08 < magnitude.max() < 0.4


def test_operators_have_their_own_tempo():
    def strokes_per_second(operator):
        rates = []
        for seed in range(3):
            ext = extraction(11, seed=seed, operator=operator, duration_s=40.0)
            moving = ext.truth != REST
            rates.append(np.sum(np.diff(ext.truth[moving]) != 0) / (moving.mean() * 40.0))
        return np.mean(rates)
    assert strokes_per_second("surgeon-c") > strokes_per_second("surgeon-b")


def test_truth_codes_are_valid_and_match_the_motion():
    for code in (21, 13, 37):
        ext = extraction(code, seed=4, noise=False)
        assert set(np.unique(ext.truth)) <= set(range(len(MOTIONS)))
        assert ext.truth[0] == REST and ext.truth[-1] == REST  # grip, and after the pull
        # Steps between two samples of the same element: a step across a boundary mixes
        # the end of one stroke with the start of the next.
        inside = ext.truth[1:] == ext.truth[:-1]
        step = np.diff(local_rotation(ext), axis=0)[inside]
        labels = ext.truth[1:][inside]
        twisting, rocking = np.isin(labels, TWIST), np.isin(labels, ROCK)
        if twisting.any():
            moved = np.abs(step[twisting]).sum(axis=0)
            assert moved[2] > 5 * (moved[0] + moved[1])
            assert np.all(step[labels == TWIST[0], 2] >= -1e-12)
            assert np.all(step[labels == TWIST[1], 2] <= 1e-12)
        if rocking.any():
            moved = np.abs(step[rocking]).sum(axis=0)
            assert moved[0] > 5 * (moved[1] + moved[2])
            assert np.all(step[labels == ROCK[0], 0] >= -1e-12)
            assert np.all(step[labels == ROCK[1], 0] <= 1e-12)
        resting = labels == REST
        assert np.abs(step[resting]).max() < 1e-3


def test_groups_get_their_taught_truth_codes():
    assert set(np.unique(extraction(11).truth)) == {REST, *TWIST}
    assert set(np.unique(extraction(16).truth)) == {REST, *ROCK}
    assert set(np.unique(extraction(13).truth)) == {REST, *TWIST, *ROCK}


# ---------------------------------------------------------------- frames and wrench


@pytest.mark.parametrize("code", [11, 33, 47])
def test_inverse_tooth_frame_recovers_the_local_rotation(code):
    truth_rot = local_rotation(extraction(code, seed=6, noise=False))
    orientation, *_ = _tooth_local(extraction(code, seed=6, noise=False))
    np.testing.assert_allclose(_rotation_since_start(orientation), truth_rot, atol=1e-9)

    noisy = extraction(code, seed=6)
    orientation, *_ = _tooth_local(noisy)
    error = _rotation_since_start(orientation) - local_rotation(noisy)
    assert np.sqrt(np.mean(error**2)) < 3e-3 and np.abs(error).max() < 1e-2
    # The raw sensor-frame rotation is not the tooth-frame one: the frame matters.
    raw = Rotation.from_quat(noisy.quaternion, scalar_first=True)
    assert np.abs(_rotation_since_start(raw) - local_rotation(noisy)).max() > 0.05


def test_wrench_round_trips_between_sensor_and_tooth_frames():
    ext = extraction(16, seed=2, noise=False)
    origin = np.asarray(ext.tooth_frame["position"])
    frame = Rotation.from_quat(ext.tooth_frame["quaternion"], scalar_first=True)
    _, _, force, torque = _tooth_local(ext)
    back_force = frame.apply(force)
    back_torque = frame.apply(torque) + np.cross(origin, back_force)
    np.testing.assert_allclose(back_force, ext.force, atol=1e-9)
    np.testing.assert_allclose(back_torque, ext.torque, atol=1e-9)

    # In the tooth frame the socket resists the rotation: torque = -k r, k ~ 5-20 N m/rad.
    r = local_rotation(ext)
    size = np.linalg.norm(r, axis=1)
    loaded = size > 0.03
    cosine = np.einsum("ij,ij->i", torque[loaded], r[loaded])
    cosine /= np.linalg.norm(torque[loaded], axis=1) * size[loaded]
    assert cosine.max() < -0.999
    k = np.linalg.norm(torque[loaded], axis=1) / size[loaded]
    assert 4.0 < k.min() and k.max() < 21.0


def test_successful_extraction_ends_with_the_pull():
    ext = extraction(21, seed=3, noise=False)
    _, position, force, _ = _tooth_local(ext)
    # Forceps handle about 10 cm up the tooth's long axis.
    assert 0.08 < position[0, 2] < 0.13
    assert position[-1, 2] - position[0, 2] > 0.01  # the tooth came out
    peak = np.argmax(force[:, 2])
    assert peak > 0.8 * len(ext.t) and force[peak, 2] > 15.0
    assert np.abs(force[-20:]).max() < 1e-6  # nothing loads the jaw once the tooth is out

    failed = extraction(21, seed=3, noise=False, successful=False)
    _, position, force, _ = _tooth_local(failed)
    assert not failed.successful
    assert abs(position[-1, 2] - position[0, 2]) < 0.005
    assert force[:, 2].max() < 10.0


# --------------------------------------------------------------------------- library


def test_library_composition(paper_library):
    assert len(paper_library) == 110
    groups = Counter(e.group for e in paper_library)
    assert set(groups) == set(GROUPS)
    assert groups["molar"] > groups["canine"] and groups["incisor"] > groups["canine"]
    jaws = Counter(e.jaw for e in paper_library)
    assert abs(jaws["upper"] / jaws["lower"] - 71 / 61) < 0.1
    operators = Counter(e.operator for e in paper_library)
    assert set(operators) == {"surgeon-a", "surgeon-b", "surgeon-c"}
    assert operators.most_common(1)[0][1] > 0.5 * len(paper_library)
    assert all(e.operator_level == "expert" and e.successful for e in paper_library)
    assert all(e.jaw == tooth(e.tooth).jaw for e in paper_library)
    pairs = [(e.specimen, e.tooth) for e in paper_library]
    assert len(set(pairs)) == len(pairs)  # no tooth extracted twice from one jaw
    for e in paper_library:  # odd specimen numbers are upper jaws
        assert (int(e.specimen.split("-")[1]) % 2 == 1) == (e.jaw == "upper")


def test_library_with_students():
    lib = library(12, seed=1, students=6, operators=("dr-x", "dr-y"))
    assert len(lib) == 18
    experts, students = lib[:12], lib[12:]
    assert {e.operator for e in experts} == {"dr-x", "dr-y"}
    assert all(e.operator_level == "student" for e in students)
    assert sum(e.successful for e in students) == 4  # about 15 in 22, as in the paper
    assert len(library(1)) == 1


# --------------------------------------------------------------------------- students


def test_student_sessions_rest_more_than_experts():
    def rest_share(make):
        return np.mean([np.mean(make(code, seed).truth == REST)
                        for code in (11, 16, 14) for seed in range(3)])
    student = rest_share(lambda code, seed: student_session(code, seed=seed, skill=0.3))
    expert = rest_share(lambda code, seed: extraction(code, seed=seed, duration_s=40.0))
    assert student > expert + 0.1
    session = student_session(11, seed=1)
    assert session.operator_level == "student" and 39.0 < session.duration_s < 40.0


def test_students_make_less_of_the_taught_motion():
    def twist_share(skill):
        return np.mean([_energy_share(student_session(11, seed=s, skill=skill))[2]
                        for s in range(4)])
    assert twist_share(0.0) < twist_share(1.0)
    expert = np.mean([_energy_share(extraction(11, seed=s))[2] for s in range(4)])
    assert twist_share(0.3) < expert


# --------------------------------------------------------------------------- to_dict


def test_to_dict_is_json_ready_and_lossless():
    ext = extraction(46, seed=0, specimen="jaw-08")
    body = ext.to_dict()
    assert set(body) == {"tooth", "operator", "operator_level", "successful", "specimen",
                         "notes", "tooth_frame", "samples"}
    assert set(body["samples"]) == {"t", "position", "quaternion", "force", "torque"}
    text = json.dumps(body)
    back = json.loads(text)
    assert back["tooth"] == 46 and back["specimen"] == "jaw-08" and back["successful"] is True
    for name in ("t", "position", "quaternion", "force", "torque"):
        np.testing.assert_array_equal(np.asarray(back["samples"][name]), getattr(ext, name))
    assert back["tooth_frame"] == ext.tooth_frame


# ------------------------------------------------------------------------ validation


def test_unknown_tooth_raises_the_teeth_error():
    with pytest.raises(ValueError) as expected:
        tooth(19)
    with pytest.raises(ValueError) as raised:
        extraction(19)
    assert str(raised.value) == str(expected.value)
    for bad in ("ab", 91, 9):
        with pytest.raises(ValueError, match="tooth"):
            extraction(bad)
    with pytest.raises(ValueError, match="tooth"):
        student_session(59)


@pytest.mark.parametrize(
    ("call", "name"),
    [
        (lambda: library(0), "n"),
        (lambda: library(-3), "n"),
        (lambda: library(2, students=-1), "students"),
        (lambda: library(2, operators=()), "operators"),
        (lambda: extraction(11, fs=0), "fs"),
        (lambda: extraction(11, fs=-100.0), "fs"),
        (lambda: extraction(11, fs=0.1, duration_s=20.0), "fs"),
        (lambda: extraction(11, duration_s=2.0), "duration_s"),
        (lambda: extraction(11, duration_s=0), "duration_s"),
        (lambda: extraction(11, seed=-1), "seed"),
        (lambda: extraction(11, operator_level="master"), "operator_level"),
        (lambda: extraction(11, operator=""), "operator"),
        (lambda: student_session(11, skill=1.5), "skill"),
        (lambda: student_session(11, duration_s=1.0), "duration_s"),
    ],
)
def test_invalid_arguments_name_the_argument(call, name):
    with pytest.raises(ValueError, match=rf"^{name}:"):
        call()


def test_local_rotation_needs_ground_truth():
    ext = extraction(11, seed=0, duration_s=10.0)
    stripped = Extraction(**{**{k: getattr(ext, k) for k in (
        "tooth", "group", "operator", "operator_level", "successful", "specimen", "t",
        "position", "quaternion", "force", "torque", "tooth_frame", "truth")}})
    with pytest.raises(ValueError, match="ext"):
        local_rotation(stripped)
