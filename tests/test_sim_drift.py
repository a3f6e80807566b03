"""The drivers' speed-factor drift: its stationary spread, memory, bounds and determinism."""

import numpy as np

from granp.sim.drift import Drift, SpeedFactorDrift

CAR = Drift(sd=0.1, tau_s=20.0)


def _paths(seed: int, ids: list[str], updates: int, drift: Drift = CAR) -> np.ndarray:
    process = SpeedFactorDrift({v: 1.2 for v in ids}, {v: drift for v in ids}, np.random.default_rng(seed), 1.0)
    return np.array([[f for _, f in process.update(ids)] for _ in range(updates)])  # [updates, vehicles]


def test_stationary_spread_and_memory():
    ids = [f"v{i:04d}" for i in range(400)]
    x = _paths(0, ids, 300) / 1.2 - 1  # relative deviation
    assert abs(x.mean()) < 0.01
    assert abs(x.std() - 0.1) < 0.006  # the clip at 2.5 sd removes about 1 %
    # Ornstein-Uhlenbeck: correlation exp(-lag / tau) at lags of 5 and 20 updates (1 s each)
    for lag in (5, 20):
        corr = np.mean(x[lag:] * x[:-lag]) / np.mean(x * x)
        assert abs(corr - np.exp(-lag / 20.0)) < 0.04
    # so the change over 3 s has the spread sd * sqrt(2 (1 - exp(-3 / tau)))
    change = (x[3:] - x[:-3]).std()
    assert abs(change - 0.1 * np.sqrt(2 * (1 - np.exp(-3 / 20.0)))) < 0.004
    assert np.abs(x).max() <= 0.25 + 1e-12


def test_zero_spread_keeps_the_sampled_factor():
    x = _paths(0, ["a", "b"], 10, Drift(sd=0.0, tau_s=20.0))
    assert (x == 1.2).all()


def test_same_seed_same_factors_whatever_the_id_order():
    a = SpeedFactorDrift({"a": 1.0, "b": 1.1}, {"a": CAR, "b": CAR}, np.random.default_rng(3), 1.0)
    b = SpeedFactorDrift({"a": 1.0, "b": 1.1}, {"a": CAR, "b": CAR}, np.random.default_rng(3), 1.0)
    for _ in range(5):
        assert sorted(a.update(["b", "a"])) == sorted(b.update(["a", "b"]))
    assert _paths(1, ["a"], 5).tolist() != _paths(2, ["a"], 5).tolist()


def test_a_vehicle_keeps_its_state_while_others_come_and_go():
    process = SpeedFactorDrift({"a": 1.0, "b": 1.0}, {"a": CAR, "b": CAR}, np.random.default_rng(0), 1.0)
    first = dict(process.update(["a"]))["a"]
    second = dict(process.update(["a", "b"]))["a"]
    # one update later the deviation keeps exp(-1/20) of itself plus a small innovation
    assert abs((second - 1) - np.exp(-1 / 20) * (first - 1)) < 4 * 0.1 * np.sqrt(1 - np.exp(-2 / 20))


def test_lag_follows_the_process_as_a_first_order_filter():
    lagged = Drift(sd=0.1, tau_s=20.0, lag_s=3.0)
    direct = SpeedFactorDrift({"a": 1.0}, {"a": CAR}, np.random.default_rng(5), 1.0)
    behind = SpeedFactorDrift({"a": 1.0}, {"a": lagged}, np.random.default_rng(5), 1.0)
    x = [dict(direct.update(["a"]))["a"] - 1 for _ in range(200)]  # the same draws, without the lag
    y = [dict(behind.update(["a"]))["a"] - 1 for _ in range(200)]
    assert y[0] == x[0]  # a new vehicle starts on the process
    keep = np.exp(-1 / 3.0)
    for k in range(1, 200):
        assert abs(y[k] - (keep * y[k - 1] + (1 - keep) * x[k])) < 1e-12
    # smoother: its one-second changes are much smaller than the process's
    assert np.std(np.diff(y)) < 0.6 * np.std(np.diff(x))
