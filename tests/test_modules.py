"""Estimator F, predictor G, HapticModel, normalisation and checkpoints (hmpc.modules)."""

from __future__ import annotations

import pytest
import torch
from tensordict import TensorDict
from torchrl.modules import set_recurrent_mode

from hmpc.config import UserError
from hmpc.keys import (
    ACTION,
    ACTION_DIM,
    ESTIMATOR_C,
    ESTIMATOR_H,
    FORCE_MAP,
    IS_INIT,
    MEAS_DIM,
    MEASUREMENT,
    N_TAXELS,
    PREDICTED_MEASUREMENTS,
    PREDICTOR_C,
    PREDICTOR_H,
)
from hmpc.modules import (
    FORCE_MAP_NORMALIZED,
    ForceMapEstimator,
    Forecast,
    HapticModel,
    MeasurementPredictor,
    Normalizer,
    load_checkpoint,
    load_haptic_model,
    read_checkpoint,
    save_checkpoint,
)
from hmpc.modules.lstm_step import lstm_step


def _normalizer(shape, seed: int, scale: float = 1.0) -> Normalizer:
    g = torch.Generator().manual_seed(seed)
    data = torch.randn(64, *shape, generator=g) * scale * (1 + torch.rand(shape, generator=g))
    return Normalizer.from_data(data + torch.randn(shape, generator=g), shape)


def _estimator(seed: int = 0, **kwargs) -> ForceMapEstimator:
    torch.manual_seed(seed)
    return ForceMapEstimator(
        _normalizer((MEAS_DIM,), seed + 1), _normalizer((N_TAXELS,), seed + 2), **kwargs
    ).eval()


def _predictor(seed: int = 0, **kwargs) -> MeasurementPredictor:
    torch.manual_seed(seed)
    predictor = MeasurementPredictor(
        _normalizer((MEAS_DIM,), seed + 3),
        _normalizer((ACTION_DIM,), seed + 4),
        _normalizer((20, MEAS_DIM), seed + 5, scale=0.1),
        **kwargs,
    ).eval()
    head = predictor.module[2].module[0]
    torch.nn.init.normal_(head.weight, std=0.3)  # the zero-initialised head would hide bugs
    return predictor


@pytest.fixture
def model() -> HapticModel:
    return HapticModel(_estimator(), _predictor()).eval()


def _seq(measurement: torch.Tensor, **extra) -> TensorDict:
    n, t = measurement.shape[:2]
    is_init = torch.zeros(n, t, 1, dtype=torch.bool)
    is_init[:, 0] = True
    return TensorDict({MEASUREMENT: measurement, IS_INIT: is_init, **extra}, batch_size=[n, t])


def _step(measurement: torch.Tensor, **extra) -> TensorDict:
    """One mid-trial step (IS_INIT unset) of (B, 13) measurements, with ``extra`` entries."""
    n = measurement.shape[0]
    is_init = torch.zeros(n, 1, dtype=torch.bool)
    return TensorDict({MEASUREMENT: measurement, IS_INIT: is_init, **extra}, batch_size=[n])


def _estimate_steps(model: HapticModel, state, measurements: torch.Tensor) -> torch.Tensor:
    """Step-mode estimator over (B, H, 13); returns the force map after the last step."""
    force_map = None
    for t in range(measurements.shape[1]):
        force_map, state = model.estimate(measurements[:, t], state)
    return force_map


# --- Normalizer --------------------------------------------------------------------------
def test_normalizer_fits_statistics_and_round_trips_exactly():
    data = torch.randn(50, 7, 13) * torch.arange(1, 14) + 5.0
    norm = Normalizer.from_data(data, (13,))
    flat = data.reshape(-1, 13).double()
    torch.testing.assert_close(norm.mean, flat.mean(0).float())
    torch.testing.assert_close(norm.std, flat.std(0, correction=0).float())
    y = norm(data)
    torch.testing.assert_close(y.reshape(-1, 13).mean(0), torch.zeros(13), atol=1e-4, rtol=0)
    torch.testing.assert_close(norm.denormalize(y), data, atol=1e-4, rtol=1e-5)
    restored = Normalizer.from_state(norm.state())
    assert torch.equal(restored.mean, norm.mean) and torch.equal(restored.std, norm.std)
    assert restored.std_floor == norm.std_floor
    assert "mean" not in norm.state_dict()  # stored by checkpoints explicitly, not as weights


def test_normalizer_std_floor_and_feature_shape():
    data = torch.zeros(10, 20, 13)
    data[..., 0] = torch.randn(10, 20)
    norm = Normalizer.from_data(data, (20, 13), std_floor=0.01)
    assert norm.feature_shape == (20, 13)
    assert (norm.std[:, 1:] == 0.01).all() and (norm.std[:, 0] > 0.01).all()


@pytest.mark.parametrize(
    ("data", "match"),
    [
        (torch.tensor([[1.0, float("nan")], [0.0, 1.0]]), "NaN or inf"),
        (torch.tensor([[1.0, float("inf")], [0.0, 1.0]]), "NaN or inf"),
        (torch.ones(4, 3), "feature shape"),
        (torch.ones(1, 2), "at least 2 samples"),
    ],
)
def test_normalizer_rejects_bad_data(data, match):
    with pytest.raises(ValueError, match=match):
        Normalizer.from_data(data, (2,))


def test_normalizer_from_state_rejects_bad_std():
    with pytest.raises(ValueError, match="non-positive std"):
        Normalizer.from_state({"mean": torch.zeros(3), "std": torch.zeros(3), "std_floor": 1e-3})


# --- Estimator F -------------------------------------------------------------------------
def test_estimator_step_mode_equals_sequence_mode():
    estimator = _estimator()
    x = torch.randn(3, 25, MEAS_DIM) * 2
    with torch.no_grad(), set_recurrent_mode(True):
        seq = estimator(_seq(x))
    assert seq[FORCE_MAP].shape == (3, 25, N_TAXELS)
    state = estimator.initial_state(3)
    steps = []
    with torch.no_grad():
        for t in range(25):
            td = TensorDict(
                {MEASUREMENT: x[:, t], IS_INIT: torch.full((3, 1), t == 0), **state},
                batch_size=[3],
            )
            out = estimator(td)
            steps.append(out[FORCE_MAP])
            state = out["next"].select(ESTIMATOR_H, ESTIMATOR_C)
    torch.testing.assert_close(torch.stack(steps, 1), seq[FORCE_MAP], atol=1e-5, rtol=1e-5)


def test_estimator_output_is_nonnegative_newtons():
    estimator = _estimator()
    with torch.no_grad(), set_recurrent_mode(True):
        out = estimator(_seq(torch.randn(8, 10, MEAS_DIM) * 3))
    raw = estimator.force_map_normalizer.denormalize(out[FORCE_MAP_NORMALIZED])
    assert (raw < 0).any(), "the test needs some negative raw outputs to check the clamp"
    torch.testing.assert_close(out[FORCE_MAP], raw.clamp_min(0))


def test_estimator_is_init_resets_hidden_state():
    estimator = _estimator()
    x = torch.randn(2, MEAS_DIM)
    junk = {k: torch.randn(2, 3, 50) for k in (ESTIMATOR_H, ESTIMATOR_C)}
    with torch.no_grad():
        fresh = estimator(TensorDict({MEASUREMENT: x, IS_INIT: torch.ones(2, 1, dtype=bool)}, [2]))
        reset = estimator(
            TensorDict({MEASUREMENT: x, IS_INIT: torch.ones(2, 1, dtype=bool), **junk}, [2])
        )
    torch.testing.assert_close(reset[FORCE_MAP], fresh[FORCE_MAP])


def test_estimator_tensor_path_equals_tensordict_path():
    estimator = _estimator()
    x, h, c = torch.randn(3, 9, MEAS_DIM) * 2, torch.randn(3, 3, 50), torch.randn(3, 3, 50)
    td = TensorDict(
        {
            MEASUREMENT: x,
            IS_INIT: torch.zeros(3, 9, 1, dtype=torch.bool),
            ESTIMATOR_H: h.unsqueeze(1).expand(3, 9, 3, 50),
            ESTIMATOR_C: c.unsqueeze(1).expand(3, 9, 3, 50),
        },
        batch_size=[3, 9],
    )
    with torch.no_grad(), set_recurrent_mode(True):
        expected = estimator(td)[FORCE_MAP]
    with torch.no_grad():
        force_map, h1, _ = estimator.run(x, h.transpose(0, 1).contiguous(), c.transpose(0, 1))
    torch.testing.assert_close(force_map, expected, atol=1e-6, rtol=1e-6)
    assert h1.shape == (3, 3, 50)  # (layers, N, hidden)
    with torch.no_grad():
        last, _, _ = estimator.run(x, h.transpose(0, 1).contiguous(), c.transpose(0, 1), True)
    torch.testing.assert_close(last, expected[:, -1:], atol=1e-6, rtol=1e-6)


def test_estimator_single_step_tensor_path_equals_tensordict_path():
    # T = 1 takes the written-out step (lstm_step), not nn.LSTM: both must agree.
    estimator = _estimator()
    x, h, c = torch.randn(5, MEAS_DIM) * 2, torch.randn(5, 3, 50), torch.randn(5, 3, 50)
    with torch.no_grad():
        out = estimator(_step(x, **{ESTIMATOR_H: h, ESTIMATOR_C: c}))
        force_map, h1, c1 = estimator.run(
            x.unsqueeze(1), h.transpose(0, 1).contiguous(), c.transpose(0, 1).contiguous()
        )
    torch.testing.assert_close(force_map[:, 0], out[FORCE_MAP], atol=1e-6, rtol=1e-6)
    torch.testing.assert_close(h1.transpose(0, 1), out["next", ESTIMATOR_H], atol=1e-6, rtol=1e-6)
    torch.testing.assert_close(c1.transpose(0, 1), out["next", ESTIMATOR_C], atol=1e-6, rtol=1e-6)


def test_lstm_step_matches_nn_lstm_and_rejects_a_sequence():
    lstm = torch.nn.LSTM(7, 11, num_layers=2, batch_first=True)
    x, h, c = torch.randn(4, 7), torch.randn(2, 4, 11), torch.randn(2, 4, 11)
    with torch.no_grad():
        y, h1, c1 = lstm_step(lstm, x, h, c)
        ref, (h_ref, c_ref) = lstm(x.unsqueeze(1), (h, c))
    torch.testing.assert_close(y, ref[:, 0], atol=1e-6, rtol=1e-6)
    torch.testing.assert_close(h1, h_ref, atol=1e-6, rtol=1e-6)
    torch.testing.assert_close(c1, c_ref, atol=1e-6, rtol=1e-6)
    with pytest.raises(ValueError, match="shape"):
        lstm_step(lstm, x.unsqueeze(1), h, c)


# --- Predictor G -------------------------------------------------------------------------
def test_predictor_shapes_and_step_equals_sequence():
    predictor = _predictor()
    x, a = torch.randn(2, 6, MEAS_DIM), torch.randn(2, 6, ACTION_DIM) * 0.1
    with torch.no_grad(), set_recurrent_mode(True):
        seq = predictor(_seq(x, **{ACTION: a}))[PREDICTED_MEASUREMENTS]
    assert seq.shape == (2, 6, 20, MEAS_DIM)
    state = predictor.initial_state(2)
    with torch.no_grad():
        for j in range(6):
            td = TensorDict(
                {MEASUREMENT: x[:, j], ACTION: a[:, j], IS_INIT: torch.full((2, 1), j == 0)},
                batch_size=[2],
            ).update(state)
            out = predictor(td)
            torch.testing.assert_close(out[PREDICTED_MEASUREMENTS], seq[:, j], atol=1e-5, rtol=1e-5)
            state = out["next"].select(PREDICTOR_H, PREDICTOR_C)


def test_predictor_tensor_path_equals_tensordict_path():
    predictor = _predictor()
    x, a = torch.randn(4, MEAS_DIM), torch.randn(4, ACTION_DIM) * 0.1
    h, c = torch.randn(4, 3, 50), torch.randn(4, 3, 50)
    with torch.no_grad():
        out = predictor(_step(x, **{ACTION: a, PREDICTOR_H: h, PREDICTOR_C: c}))
        predicted, h1, c1 = predictor.run(
            x, a, h.transpose(0, 1).contiguous(), c.transpose(0, 1).contiguous()
        )
    torch.testing.assert_close(predicted, out[PREDICTED_MEASUREMENTS], atol=1e-6, rtol=1e-6)
    torch.testing.assert_close(h1.transpose(0, 1), out["next", PREDICTOR_H])
    torch.testing.assert_close(c1.transpose(0, 1), out["next", PREDICTOR_C])


def test_untrained_predictor_forecasts_mean_change():
    delta = _normalizer((20, MEAS_DIM), 9, scale=0.1)
    predictor = MeasurementPredictor(delta_normalizer=delta)
    x = torch.randn(4, MEAS_DIM)
    td = TensorDict(
        {MEASUREMENT: x, ACTION: torch.zeros(4, 4), IS_INIT: torch.ones(4, 1).bool()}, [4]
    )
    with torch.no_grad():
        out = predictor(td)[PREDICTED_MEASUREMENTS]
    torch.testing.assert_close(out, x.unsqueeze(1) + delta.mean)


# --- HapticModel ---------------------------------------------------------------------------
def test_initial_state_layout(model):
    state = model.initial_state(5)
    assert state.batch_size == (5,)
    for key in (ESTIMATOR_H, ESTIMATOR_C, PREDICTOR_H, PREDICTOR_C):
        assert state[key].shape == (5, 3, 50) and not state[key].any()
    assert state[IS_INIT].shape == (5, 1) and state[IS_INIT].all()


def test_estimate_matches_sequence_mode_and_leaves_input_state_alone(model):
    x = torch.randn(2, 15, MEAS_DIM)
    with torch.no_grad(), set_recurrent_mode(True):
        seq = model.estimator(_seq(x))[FORCE_MAP]
    state = model.initial_state(2)
    first = state.clone()
    with torch.no_grad():
        for t in range(15):
            force_map, state = model.estimate(x[:, t], state)
            torch.testing.assert_close(force_map, seq[:, t], atol=1e-5, rtol=1e-5)
    assert not state[IS_INIT].any()
    assert (first == model.initial_state(2)).all()
    kept = model.estimate(x[:, 0], first.set("trial_step", torch.zeros(2, 1)))[1]
    assert "trial_step" in kept.keys()  # keys a caller keeps in the state survive


def test_forecast_shapes_and_batched_equals_per_candidate(model):
    x = torch.randn(2, MEAS_DIM)
    actions = torch.randn(2, 5, ACTION_DIM) * 0.1
    with torch.no_grad():
        _, state = model.estimate(x, model.initial_state(2))
        fc = model.forecast(x, state, actions, horizon_steps=20)
        assert isinstance(fc, Forecast)
        assert fc.force_map.shape == (2, 5, N_TAXELS)
        assert fc.measurements.shape == (2, 5, 20, MEAS_DIM)
        assert fc.predictor_state.batch_size == (2, 5)
        assert (fc.force_map >= 0).all()
        for k in range(5):
            single = model.forecast(x, state, actions[:, k : k + 1], horizon_steps=20)
            torch.testing.assert_close(single.force_map[:, 0], fc.force_map[:, k])
            torch.testing.assert_close(single.measurements[:, 0], fc.measurements[:, k])


def test_forecast_short_horizon_uses_first_steps(model):
    x, actions = torch.randn(1, MEAS_DIM), torch.randn(1, 3, ACTION_DIM) * 0.1
    with torch.no_grad():
        _, state = model.estimate(x, model.initial_state(1))
        full = model.forecast(x, state, actions, 20)
        short = model.forecast(x, state, actions, 7)
        torch.testing.assert_close(short.measurements, full.measurements[:, :, :7])
        expected = _estimate_steps(model, state.expand(3).clone(), full.measurements[0, :, :7])
    torch.testing.assert_close(short.force_map[0], expected, atol=1e-5, rtol=1e-5)


def test_forecast_beyond_20_steps_is_manual_composition(model):
    x, actions = torch.randn(2, MEAS_DIM), torch.randn(2, 3, ACTION_DIM) * 0.1
    horizon = 47
    with torch.no_grad():
        _, state = model.estimate(x, model.initial_state(2))
        fc = model.forecast(x, state, actions, horizon)
        assert fc.measurements.shape == (2, 3, horizon, MEAS_DIM)
        for b in range(2):
            for k in range(3):
                pred_state = state[b : b + 1].select(PREDICTOR_H, PREDICTOR_C)
                current, segments = x[b : b + 1], []
                for _ in range(3):  # ceil(47 / 20) predictor steps, same action
                    td = TensorDict(
                        {
                            MEASUREMENT: current,
                            ACTION: actions[b : b + 1, k],
                            IS_INIT: torch.zeros(1, 1).bool(),
                        },
                        batch_size=[1],
                    ).update(pred_state)
                    out = model.predictor(td)
                    segments.append(out[PREDICTED_MEASUREMENTS])
                    pred_state = out["next"].select(PREDICTOR_H, PREDICTOR_C)
                    current = out[PREDICTED_MEASUREMENTS][:, -1]
                manual = torch.cat(segments, 1)[:, :horizon]
                torch.testing.assert_close(fc.measurements[b, k], manual[0], atol=1e-5, rtol=1e-5)
                force_map = _estimate_steps(model, state[b : b + 1], manual)
                torch.testing.assert_close(fc.force_map[b, k], force_map[0], atol=1e-5, rtol=1e-5)


def test_commit_keeps_the_chosen_candidate_state(model):
    x, actions = torch.randn(2, MEAS_DIM), torch.randn(2, 4, ACTION_DIM) * 0.1
    index = torch.tensor([2, 0])
    with torch.no_grad():
        _, state = model.estimate(x, model.initial_state(2))
        fc = model.forecast(x, state, actions, 20)
        committed = model.commit(state, fc, index)
        chosen = actions[torch.arange(2), index].unsqueeze(1)
        alone = model.forecast(x, state, chosen, 20)
    for key in (PREDICTOR_H, PREDICTOR_C):
        torch.testing.assert_close(committed[key], alone.predictor_state[key][:, 0])
        torch.testing.assert_close(committed[key], fc.predictor_state[key][torch.arange(2), index])
        assert not torch.equal(committed[key], state[key])
    for key in (ESTIMATOR_H, ESTIMATOR_C):
        assert torch.equal(committed[key], state[key])


def test_is_init_rows_restart_both_recurrent_states(model):
    x = torch.randn(2, MEAS_DIM)
    with torch.no_grad():
        state = model.initial_state(2)
        for _ in range(5):
            _, state = model.estimate(torch.randn(2, MEAS_DIM), state)
        fc = model.forecast(x, state, torch.zeros(2, 1, ACTION_DIM), 20)
        state = model.commit(state, fc, torch.zeros(2, dtype=torch.long))
        state[IS_INIT][1] = True  # trial 1 restarts
        restarted, _ = model.estimate(x, state)
        fresh, _ = model.estimate(x, model.initial_state(2))
    torch.testing.assert_close(restarted[1], fresh[1])
    assert not torch.allclose(restarted[0], fresh[0])


def _bad_calls(model: HapticModel):
    x, a = torch.zeros(2, MEAS_DIM), torch.zeros(2, 3, ACTION_DIM)
    s = model.initial_state(2)
    fc = model.forecast(x, s, a, 20)
    nan = x.clone()
    nan[0, 3] = float("nan")
    inf_a = a.clone()
    inf_a[1, 2, 0] = float("inf")
    return [
        (lambda: model.estimate(torch.zeros(2, 12), s), "measurement must have shape"),
        (lambda: model.estimate(torch.zeros(13), s), "measurement must have shape"),
        (lambda: model.estimate(nan, s), "measurement contains NaN"),
        (lambda: model.estimate(x.long(), s), "floating point"),
        (lambda: model.estimate(x, s.exclude(PREDICTOR_C)), "missing key 'predictor_c'"),
        (lambda: model.estimate(x, model.initial_state(3)), "batch size"),
        (lambda: model.estimate(x, {"a": 1}), "state must be a TensorDict"),
        (lambda: model.forecast(x, s, torch.zeros(2, 3, 3), 20), "actions must have shape"),
        (lambda: model.forecast(x, s, torch.zeros(3, 3, 4), 20), "actions must have shape"),
        (lambda: model.forecast(x, s, inf_a, 20), "actions contains NaN or inf"),
        (lambda: model.forecast(x, s, a, 0), "horizon_steps must be >= 1"),
        (lambda: model.forecast(x, s, a, 2.5), "horizon_steps must be an int"),
        (lambda: model.forecast(x, s, a, True), "horizon_steps must be an int"),
        (lambda: model.commit(s, fc, torch.tensor([0, 3])), r"index values must lie in \[0, 3\)"),
        (lambda: model.commit(s, fc, torch.tensor([0.0, 1.0])), "integer"),
        (lambda: model.commit(s, fc, torch.tensor([0])), "index must have shape"),
        (lambda: model.commit(s, "fc", torch.tensor([0, 1])), "forecast must be a Forecast"),
        (lambda: model.commit(s, fc._replace(predictor_state=s), torch.tensor([0, 1])), "(B, K)"),
    ]


def test_bad_inputs_raise_clear_errors(model):
    with torch.no_grad():
        calls = _bad_calls(model)
        for call, match in calls:
            with pytest.raises(ValueError, match=match):
                call()


# --- checkpoints ---------------------------------------------------------------------------
def test_checkpoint_round_trip(tmp_path):
    estimator, predictor = _estimator(hidden_size=16, num_layers=2), _predictor()
    recipe = {"optim": {"lr": 1e-3}, "seed": 3}
    e_path = save_checkpoint(tmp_path / "e.pt", estimator, recipe=recipe, dataset_fingerprint="fp")
    p_path = save_checkpoint(tmp_path / "p.pt", predictor, dataset_fingerprint="fp")
    assert e_path.stat().st_size < 200_000 and p_path.stat().st_size < 500_000
    loaded = load_checkpoint(e_path, kind="estimator")
    assert loaded.config == estimator.config and not loaded.training
    for name, norm in estimator.normalizers().items():
        assert torch.equal(loaded.normalizers()[name].mean, norm.mean)
        assert torch.equal(loaded.normalizers()[name].std, norm.std)
    payload = read_checkpoint(e_path)
    assert payload["recipe"] == recipe and payload["dataset_fingerprint"] == "fp"
    x = torch.randn(2, 9, MEAS_DIM)
    with torch.no_grad(), set_recurrent_mode(True):
        assert torch.equal(loaded(_seq(x))[FORCE_MAP], estimator(_seq(x))[FORCE_MAP])
    pair = load_haptic_model(e_path, p_path)
    assert isinstance(pair, HapticModel)
    with torch.no_grad():
        state = pair.initial_state(1)
        _, state = pair.estimate(x[:1, 0], state)
        fc = pair.forecast(x[:1, 0], state, torch.zeros(1, 2, ACTION_DIM), 25)
    assert fc.force_map.shape == (1, 2, N_TAXELS)


def test_checkpoint_mismatches_raise(tmp_path):
    path = save_checkpoint(tmp_path / "e.pt", _estimator())
    with pytest.raises(ValueError, match="expected a predictor checkpoint, got a estimator"):
        load_checkpoint(path, kind="predictor")
    with pytest.raises(ValueError, match="expected a estimator checkpoint"):
        load_haptic_model(save_checkpoint(tmp_path / "p.pt", _predictor()), path)

    payload = torch.load(path, weights_only=True)
    payload["config"]["hidden_size"] = 32
    torch.save(payload, tmp_path / "arch.pt")
    with pytest.raises(ValueError, match="do not match the architecture"):
        load_checkpoint(tmp_path / "arch.pt")

    payload = torch.load(path, weights_only=True)
    payload["config"]["measurement_dim"] = 12
    torch.save(payload, tmp_path / "size.pt")
    with pytest.raises(ValueError, match="measurement_dim=12 but this build uses 13"):
        load_checkpoint(tmp_path / "size.pt")

    payload = torch.load(path, weights_only=True)
    payload["normalizers"]["force_map"]["mean"] = torch.zeros(36)
    payload["normalizers"]["force_map"]["std"] = torch.ones(36)
    torch.save(payload, tmp_path / "norm.pt")
    with pytest.raises(ValueError, match="force_map normalizer has feature shape"):
        load_checkpoint(tmp_path / "norm.pt")

    torch.save({"weights": 1}, tmp_path / "other.pt")
    with pytest.raises(ValueError, match="not an hmpc checkpoint"):
        load_checkpoint(tmp_path / "other.pt")
    with pytest.raises(UserError, match="no checkpoint at"):
        load_checkpoint(tmp_path / "missing.pt")
