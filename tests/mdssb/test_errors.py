"""Bad input raises `mdssb.InputError`, naming the field at fault in ``.field``."""

from __future__ import annotations

import pickle

import numpy as np
import pytest

from mdssb import (
    MDSSB,
    InputError,
    analysis,
    mining,
    preprocess,
    preprocess_many,
    sweep,
    synthetic,
    teeth,
    validate_recording,
)
from mdssb.stream import StreamingLabeller

N = 5
T = np.arange(N) / 100
POSITION = np.zeros((N, 3))
QUATERNION = np.tile([1.0, 0.0, 0.0, 0.0], (N, 1))


def _with(row: int, value, array=POSITION):
    out = np.array(array, dtype=np.float64)
    out[row] = value
    return out


def _raises(call) -> InputError:
    with pytest.raises(InputError) as info:
        call()
    error = info.value
    assert isinstance(error, ValueError)
    assert str(error) == f"{error.field}: {error.detail}"
    return error


RECORDING = [
    ("t", lambda: validate_recording([], [], []), "the recording has no samples"),
    ("t", lambda: validate_recording(T[::-1], POSITION, QUATERNION), "strictly increasing"),
    ("t", lambda: validate_recording("soon", POSITION, QUATERNION), "must be numbers"),
    ("position", lambda: validate_recording(T, POSITION[:4], QUATERNION),
     "has 4 rows but t has 5 samples"),
    ("quaternion", lambda: validate_recording(T, POSITION, _with(2, 0.0, QUATERNION)),
     "sample 2 has norm 0"),
    ("force", lambda: validate_recording(T, POSITION, QUATERNION, _with(3, np.nan)),
     "sample 3 is not finite"),
    ("torque", lambda: validate_recording(T, POSITION, QUATERNION, POSITION, [["a"] * 3] * N),
     "must be numbers"),
]


@pytest.mark.parametrize(("field", "call", "detail"), RECORDING,
                         ids=[f"{f}-{d}" for f, _, d in RECORDING])
def test_a_bad_recording_names_its_array(field, call, detail):
    error = _raises(call)
    assert error.field == field and detail in error.detail


def test_the_message_reads_as_before_and_the_parts_as_fields():
    error = _raises(lambda: validate_recording(T, POSITION[:4], QUATERNION))
    assert str(error) == "position: has 4 rows but t has 5 samples"
    assert (error.field, error.detail) == ("position", "has 4 rows but t has 5 samples")


PREPROCESS = [
    ("tooth_frame", {"tooth_frame": {"origin": [0, 0, 0]}}),
    ("tooth_frame.position", {"tooth_frame": {"position": [0, 0], "quaternion": [1, 0, 0, 0]}}),
    ("tooth_frame.quaternion", {"tooth_frame": {"position": [0, 0, 0], "quaternion": [0] * 4}}),
    ("channels", {"channels": ["qq"]}),
    ("channels", {"channels": ["fz"]}),  # no force samples
    ("cutoff", {"cutoff": 80}),
    ("order", {"order": 0}),
    ("savgol_window", {"savgol_window": 0}),
    ("savgol_order", {"savgol_window": 5, "savgol_order": 5}),
    ("fs", {"fs": 0}),
]


@pytest.mark.parametrize(("field", "settings"), PREPROCESS, ids=[f for f, _ in PREPROCESS])
def test_preprocess_names_the_setting(field, settings):
    assert _raises(lambda: preprocess(T, POSITION, QUATERNION, **settings)).field == field


def test_preprocess_of_an_object_without_samples_names_itself():
    error = _raises(lambda: preprocess({"t": T}))
    assert str(error) == "preprocess: pass t, position and quaternion, or a recording object"


def test_preprocess_many_names_the_recording_and_keeps_its_message():
    good = {"t": T, "position": POSITION, "quaternion": QUATERNION}
    bad = dict(good, position=_with((0, 0), np.nan))
    error = _raises(lambda: preprocess_many([good, bad]))
    assert error.field == "recordings[1]"
    assert error.detail == "position: sample 0 is not finite ([nan, 0.0, 0.0])"


@pytest.mark.parametrize(("field", "value"), [
    ("l_seg", 1), ("m_sim", -1.0), ("q", 1.5), ("min_cluster_size", 0), ("n_iter", 0),
    ("fs", 0), ("n_bootstrap", -1), ("n_shards", 0)])
def test_mdssb_names_the_parameter(field, value):
    assert _raises(lambda: MDSSB(**{field: value}).fit([np.zeros((300, 3))])).field == field


@pytest.mark.parametrize(("field", "features", "kw"), [
    ("features", [], {}),
    ("features", [np.zeros((50, 3))], {}),
    ("features[0]", [np.zeros(300)], {}),
    ("features[1]", [np.zeros((300, 3)), np.zeros((300, 2))], {}),
    ("channels", [np.zeros((300, 3))], {"channels": ["a", "b"]}),
])
def test_fit_names_the_features_or_channels(field, features, kw):
    assert _raises(lambda: MDSSB(m_sim=0.01).fit(features, **kw)).field == field


def test_auto_on_flat_data_points_at_m_sim():
    error = _raises(lambda: MDSSB(m_sim="auto").fit([np.zeros((500, 3))]))
    assert error.field == "m_sim" and "flat" in error.detail


def test_predict_and_from_dict_name_their_input(fitted):
    assert _raises(lambda: fitted.predict([np.zeros((300, 2))])).field == "features[0]"
    assert _raises(lambda: MDSSB.from_dict({"format": "other"})).field == "library"


def test_a_tooth_code_is_named_tooth():
    error = _raises(lambda: teeth.tooth(19))
    assert str(error) == "tooth: 19 has position 9; permanent quadrant 1 holds positions 1-8"
    assert _raises(lambda: synthetic.extraction("ab")).field == "tooth"


@pytest.mark.parametrize(("field", "kw"), [
    ("lookahead_s", {"lookahead_s": -1}),
    ("context_s", {"context_s": -1}),
    ("preprocessing", {"preprocessing": {"wobble": 1}}),
    ("preprocessing.channels", {"preprocessing": {"channels": ["fx", "fy", "fz"]}}),
    ("tooth_frame.quaternion", {"tooth_frame": {"position": [0, 0, 0],
                                                "quaternion": [0, 0, 0, 0]}}),
])
def test_the_labeller_names_its_setting(fitted, field, kw):
    assert _raises(lambda: StreamingLabeller(fitted, **kw)).field == field


def test_the_labeller_names_the_bad_samples(fitted):
    assert _raises(lambda: StreamingLabeller(42)).field == "model_or_library"
    labeller = StreamingLabeller(fitted)
    labeller.push(T, POSITION, QUATERNION)
    assert _raises(lambda: labeller.push(T, POSITION, QUATERNION)).field == "t"  # not after
    later = T + 1.0
    assert _raises(lambda: labeller.push(later, _with(1, np.inf), QUATERNION)).field == \
        "position"
    error = _raises(lambda: labeller.push(later, [["x", 0, 0]] * N, QUATERNION))
    assert (error.field, error.detail) == ("position", "must be numbers, shape (5, 3)")
    assert labeller.n_samples == N  # nothing bad was kept


@pytest.mark.parametrize(("field", "grid"), [
    ("l_seg", {"l_seg": []}), ("q", {"q": 0.5}), ("m_sim", {"m_sim": [0.01, -1]}),
    ("l_seg", {"l_seg": [100, 1]})])
def test_sweep_names_the_axis(field, grid):
    assert _raises(lambda: sweep([np.zeros((300, 3))], **grid)).field == field


def test_analysis_names_its_argument():
    labels = [np.zeros(10, dtype=int)]
    assert _raises(lambda: analysis.prevalence(labels, ["molar", "molar"], 1)).field == "groups"
    assert _raises(lambda: analysis.prevalence(labels, ["molar"], 1, confidence=1)).field == \
        "confidence"
    assert _raises(lambda: analysis.prevalence(labels, ["molar"], 1, n_bootstrap=-1)).field \
        == "n_bootstrap"
    assert _raises(lambda: analysis.fourier_baseline([np.zeros((10, 2))], ["molar"],
                                                     ["rx"])).field == "features"
    assert _raises(lambda: analysis.feedback([1], 10, [], {}, 46)).field == "explained"
    assert _raises(lambda: analysis.feedback([], 10, [], {}, 19)).field == "tooth"


def test_mining_and_synthetic_name_their_argument():
    assert _raises(lambda: mining.mine_primitives([[1, 2]], q=2)).field == "q"
    assert _raises(lambda: mining.mine_primitives([[1, "a"]])).field == "S[0]"
    assert _raises(lambda: mining.instance_spans([], [], l_seg=0)).field == "l_seg"
    assert _raises(lambda: synthetic.extraction(11, seed=-1)).field == "seed"
    assert _raises(lambda: synthetic.library(0)).field == "n"


def test_figures_name_their_argument(fitted, expert_features):
    plots = pytest.importorskip("mdssb.plots")
    assert _raises(lambda: plots.figure("nonsense", fitted)).field == "figure"
    assert _raises(lambda: plots.figure("fourier", fitted)).field == "features"
    assert _raises(lambda: plots.primitive_overlay(fitted, 999)).field == "primitive"
    assert _raises(lambda: plots.render(plots.Figure(), "pdf")).field == "format"


def test_an_input_error_pickles_with_both_parts():
    error = _raises(lambda: preprocess(T, POSITION, QUATERNION, channels=["qq"]))
    back = pickle.loads(pickle.dumps(error))
    assert type(back) is InputError
    assert (back.field, back.detail, str(back)) == (error.field, error.detail, str(error))
