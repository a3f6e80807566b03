import numpy as np
import pandas as pd
import pytest

from granp.io.derive import build_recording

UPPER = [8.5, 12.25, 16.0, 19.75]
LOWER = [22.0, 25.75, 29.5, 33.25]
FPS = 25
N_FRAMES = 100


def lane_centre(lane_id: int) -> float:
    marks = UPPER + LOWER
    edges = {2: 0, 3: 1, 4: 2, 6: 4, 7: 5, 8: 6}
    i = edges[lane_id]
    return (marks[i] + marks[i + 1]) / 2


def _vehicle(vid, x0, vx, lanes, yacc=0.0):
    t = np.arange(N_FRAMES) / FPS
    lanes = np.broadcast_to(np.asarray(lanes), (N_FRAMES,))
    return pd.DataFrame(
        {
            "id": vid,
            "frame": np.arange(1, N_FRAMES + 1),
            "x_center": x0 + vx * t,
            "y_center": [lane_centre(int(lane)) for lane in lanes],
            "xVelocity": vx,
            "yVelocity": 0.0,
            "xAcceleration": 0.0,
            "yAcceleration": yacc,
            "laneId": lanes,
        }
    )


def handmade_tracks(collide: bool = False):
    """Five vehicles for 4 s with known neighbours, headways and one lane change.

    1 and 2: cars, direction 2, lane 7, 30 m/s, 2 is 30 m ahead of 1 (gap 25.5 m).
    4: car, direction 2, lane 6 (left of lane 7 for direction 2) beside 1.
    3: truck, direction 1, -27.5 m/s, lane 3 then lane 4 from frame 51.
    5: car, direction 1, lane 4, 40 m ahead of 3 (ahead = smaller x).
    """
    lanes3 = np.where(np.arange(N_FRAMES) < 50, 3, 4)
    tracks = pd.concat(
        [
            _vehicle(1, 100.0, 30.0, 7),
            _vehicle(2, 130.0, 30.0, 7),
            _vehicle(3, 310.0, -27.5, lanes3, yacc=0.5),
            _vehicle(4, 100.0 if not collide else 101.0, 30.0, 6 if not collide else 7),
            _vehicle(5, 270.0, -27.5, 4),
        ],
        ignore_index=True,
    )
    vehicles = pd.DataFrame(
        {
            "id": [1, 2, 3, 4, 5],
            "class": ["Car", "Car", "Truck", "Car", "Car"],
            "drivingDirection": [2, 2, 1, 2, 1],
            "length": [4.5, 4.5, 15.0, 4.5, 4.5],
            "width": [1.8, 1.8, 2.5, 1.8, 1.8],
        }
    )
    return tracks, vehicles


def handmade_recording(collide: bool = False, recording_id: int = 1):
    tracks, vehicles = handmade_tracks(collide)
    return build_recording(tracks, vehicles, UPPER, LOWER, FPS, recording_id=recording_id, window_length=420.0)


@pytest.fixture
def recording():
    return handmade_recording()


def synthetic_recording(vehicles, fps=25, recording_id=1):
    """A recording from motion functions: each vehicle is a dict with id, direction,
    frames (first, last), x(t), y(t) (centre, image metres) and lane(t); t in seconds
    with t = (frame - 1) / fps. Optional: cls, length, width."""
    parts, rows = [], []
    for v in vehicles:
        frames = np.arange(v["frames"][0], v["frames"][1] + 1)
        t = (frames - 1) / fps
        x, y = np.vectorize(v["x"])(t).astype(float), np.vectorize(v["y"])(t).astype(float)
        vx = np.gradient(x, t) if len(t) > 1 else np.zeros(1)
        ax = np.gradient(vx, t) if len(t) > 1 else np.zeros(1)
        parts.append(
            pd.DataFrame(
                {
                    "id": v["id"],
                    "frame": frames,
                    "x_center": x,
                    "y_center": y,
                    "xVelocity": vx,
                    "yVelocity": np.gradient(y, t) if len(t) > 1 else 0.0,
                    "xAcceleration": ax,
                    "yAcceleration": 0.0,
                    "laneId": np.vectorize(v["lane"])(t).astype(np.int64),
                }
            )
        )
        rows.append((v["id"], v.get("cls", "Car"), v["direction"], v.get("length", 4.0), v.get("width", 2.0)))
    tracks = pd.concat(parts, ignore_index=True).sort_values(["id", "frame"], ignore_index=True)
    veh = pd.DataFrame(rows, columns=["id", "class", "drivingDirection", "length", "width"])
    rec = build_recording(tracks, veh, UPPER, LOWER, fps, recording_id=recording_id, window_length=420.0)
    # Exact positions (build_recording rounds to highD's centimetres).
    rec.tracks["x"] = tracks["x_center"].to_numpy() - rec.tracks["width"].to_numpy() / 2
    rec.tracks["y"] = tracks["y_center"].to_numpy() - rec.tracks["height"].to_numpy() / 2
    rec.tracks["xVelocity"] = tracks["xVelocity"].to_numpy()
    rec.tracks["xAcceleration"] = tracks["xAcceleration"].to_numpy()
    return rec


def traffic_vehicles(n=40, seed=0, seconds=20.0, fps=25):
    """Vehicles in three lanes of direction 2 with smooth speed changes and some lane changes."""
    rng = np.random.default_rng(seed)
    out = []
    last = int(seconds * fps) + 1
    for i in range(1, n + 1):
        lane = int(rng.choice([6, 7, 8]))
        x0 = float(rng.uniform(0, 150))
        v0, amp, freq = float(rng.uniform(22, 34)), float(rng.uniform(0, 2)), float(rng.uniform(0.05, 0.3))
        change = rng.random() < 0.3
        t_change = float(rng.uniform(4, seconds - 4))
        to = lane - 1 if lane > 6 else lane + 1
        y0, y1 = lane_centre(lane), lane_centre(to)

        def x(t, x0=x0, v0=v0, amp=amp, freq=freq):
            return x0 + v0 * t + amp / (2 * np.pi * freq) * (1 - np.cos(2 * np.pi * freq * t))

        def y(t, y0=y0, y1=y1, tc=t_change, change=change):
            if not change:
                return y0
            s = np.clip((t - tc + 2) / 4, 0, 1)
            return y0 + (y1 - y0) * (3 * s**2 - 2 * s**3)

        def lane_of(t, lane=lane, to=to, tc=t_change, change=change):
            return to if change and t >= tc else lane

        out.append({"id": i, "direction": 2, "frames": (1, last), "x": x, "y": y, "lane": lane_of})
    return out


@pytest.fixture(scope="session")
def tiny_prepared(tmp_path_factory):
    """A small prepared dataset (two synthetic recordings) for model and command tests."""
    from granp.data.preparation import prepare
    from granp.io.highd import write_recording

    root = tmp_path_factory.mktemp("tiny")
    for rid in (1, 2):
        write_recording(synthetic_recording(traffic_vehicles(seed=rid), recording_id=rid), root / "highd")
    prepare(root / "highd", root / "prep", log=lambda *_: None)
    return root / "prep"


TINY_CONFIG = {"batch_size": 48, "options": {"hidden": 16, "heads": 2, "context": "paper", "context_size": 16,
                                             "eval_context_size": 32, "z_samples": 3}}  # fmt: skip

# Small options of every registered model, so that every test runs in seconds on two cores.
TINY_MODEL_OPTIONS = {
    "cv": {},
    "granp": TINY_CONFIG["options"],
    "granp-paper": TINY_CONFIG["options"],
    "slstm": {"encoder_size": 16, "decoder_size": 16, "input_embedding": 8, "dyn_embedding": 8, "social_fc": 8,
              "pretrain_epochs": 0},
    "slstm-ar": {"embedding": 8, "social_embedding": 8, "hidden": 16},
    "cslstm": {"encoder_size": 16, "decoder_size": 16, "input_embedding": 8, "dyn_embedding": 8,
               "conv1_filters": 8, "conv2_filters": 4, "pretrain_epochs": 0},
    "nlslstm": {"encoder_size": 16, "decoder_size": 16, "input_embedding": 8, "dyn_embedding": 8,
                "local_filters": 8, "attention_dim": 8, "heads": 2, "pretrain_epochs": 0},
    "pip": {"input_embedding": 8, "encoder_size": 16, "decoder_size": 16, "dyn_embedding": 8, "conv1_filters": 8,
            "conv2_filters": 4, "fuse_enc_size": 4, "pretrain_epochs": 0},
    "sgan": {"embedding": 8, "encoder_hidden": 8, "decoder_hidden": 16, "mlp_dim": 16, "bottleneck_dim": 8,
             "pool_hidden": 16, "noise_dim": 4, "disc_hidden": 8, "best_k": 3, "eval_samples": 5},
}  # fmt: skip


@pytest.fixture(scope="session")
def tiny_run(tiny_prepared, tmp_path_factory):
    """GRANP trained for one epoch on `tiny_prepared` with a small config, through the CLI."""
    import yaml

    from granp.cli import main

    root = tmp_path_factory.mktemp("run")
    cfg = root / "tiny.yaml"
    cfg.write_text(yaml.safe_dump(TINY_CONFIG))
    out = root / "run"
    argv = [
        "train",
        "--data",
        str(tiny_prepared),
        "--out",
        str(out),
        "--config",
        str(cfg),
        "--max-epochs",
        "1",
        "--quiet",
    ]
    assert main(argv) == 0
    return {"out": out, "cfg": cfg, "data": tiny_prepared}


@pytest.fixture(scope="module")
def one_thread():
    """One intra-op thread: on a 2-core machine that also runs other jobs, more only contend."""
    import torch

    n = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(n)


def one_line_error(capsys, *parts) -> str:
    """The one line a command printed to stderr, once it holds every one of `parts`."""
    err = capsys.readouterr().err
    lines = err.strip().splitlines()
    assert len(lines) == 1, err
    for part in parts:
        assert part in lines[0], lines[0]
    return lines[0]


def elbo_steps(model, ctx: dict, tgt: dict, steps: int, lr: float = 3e-3) -> list[float]:
    """The ELBO loss of `steps` Adam steps of a GRANP `model` on one context and target batch."""
    import torch

    from granp.losses.elbo import elbo_loss

    opt = torch.optim.Adam(model.parameters(), lr=lr)
    losses = []
    for _ in range(steps):
        pred, post, prior, _ = model.training_forward(ctx, tgt)
        out = elbo_loss(pred, tgt["fut"], post, prior)
        opt.zero_grad()
        out["loss"].backward()
        opt.step()
        losses.append(out["loss"].item())
        assert out["kl"].item() >= 0
    return losses
