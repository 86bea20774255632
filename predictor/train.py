"""Training loops of the policy network and the RNN baseline: seeded, early-stopped, validated by episode."""

from __future__ import annotations

import copy
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np
import torch

from predictor.base import N_POLICIES
from predictor.dataset import LanemapFn, Samples, build_samples, episode_paths, load_episode, split_episodes
from predictor.features import KINEMATIC_FEATURES
from predictor.network import PolicyNet
from predictor.rnn import RNNEncoderDecoder
from predictor.tracking import SENSOR_NOISE
from sim.types import FRAME_DT, Policy

POLICY_DEFAULTS = {"lr": 1e-3, "dropout": 0.2}  # best of a small sweep on 24 collected episodes
MANEUVERS = (Policy.TURN_LEFT, Policy.TURN_RIGHT, Policy.LANE_CHANGE_LEFT, Policy.LANE_CHANGE_RIGHT)


@dataclass(frozen=True)
class TrainConfig:
    """Optimiser settings shared by both trainers."""

    epochs: int = 30
    seed: int = 0
    batch_size: int = 256
    lr: float = 3e-3
    patience: int = 5  # epochs without validation improvement (policy: accuracy, rnn: loss) before stopping
    hidden: int = 64
    layers: int = 2
    class_weighting: str = "none"  # "none" (calibrated probabilities, which the hedged modes need) or "sqrt"
    dropout: float = 0.0  # policy network: between LSTM layers and before the head
    weight_decay: float = 0.0  # Adam L2 penalty
    progress: bool = True  # for the caller: show progress through `on_epoch` (predictor/ itself prints nothing)
    threads: int = 1  # torch intra-op threads while training (more threads thrash on a shared 2-core machine)
    modes: int = 0  # rnn: K trajectories of the multi-head decoder (winner-takes-all), 0 for the single head only
    cv_residual: bool = True  # rnn: the heads predict the departure from constant velocity (`RNNEncoderDecoder`)

    def __post_init__(self) -> None:
        if isinstance(self.modes, bool) or int(self.modes) != self.modes or not 0 <= self.modes <= 16:
            raise ValueError(f"TrainConfig.modes = {self.modes!r}; expected an integer in 0..16")
        if not isinstance(self.cv_residual, bool):
            raise ValueError(f"TrainConfig.cv_residual = {self.cv_residual!r}; expected a bool")
        for name in ("epochs", "batch_size", "patience", "hidden", "layers", "threads"):
            v = getattr(self, name)
            if isinstance(v, bool) or int(v) != v or v < 1:
                raise ValueError(f"TrainConfig.{name} = {v!r}; expected a positive integer")
        if not self.lr > 0:
            raise ValueError(f"TrainConfig.lr = {self.lr!r}; expected > 0")
        if not (0.0 <= self.dropout < 1.0 and self.weight_decay >= 0.0):
            raise ValueError(f"TrainConfig dropout = {self.dropout!r}, weight_decay = {self.weight_decay!r}; "
                             "expected dropout in [0, 1) and weight_decay >= 0")
        if self.class_weighting not in ("none", "sqrt"):
            raise ValueError(f"TrainConfig.class_weighting = {self.class_weighting!r}; expected 'none' or 'sqrt'")


@dataclass(frozen=True)
class TrainReport:
    """Outcome of one training run (all plain values, so it can sit in a checkpoint or a JSON file)."""

    kind: str  # "policy" or "rnn"
    n_train: int  # windows
    n_val: int
    n_train_episodes: int
    n_val_episodes: int
    use_context: bool
    epochs_run: int
    best_epoch: int
    val_loss: float
    val_accuracy: float = float("nan")  # top-1 (policy)
    val_accuracy_player: float = float("nan")  # top-1 on the player car's windows only (agent id 0)
    val_ade: float = float("nan")  # [m] (rnn)
    val_fde: float = float("nan")  # [m] (rnn)
    val_min_ade: float = float("nan")  # [m] (rnn with modes): the best of the K modes per window
    val_min_fde: float = float("nan")  # [m] (rnn with modes)
    mode_history: list = field(default_factory=list)  # rnn with modes: [epoch, train, val, val minADE] of stage 2
    mode_best_epoch: int = 0
    mode_epochs_run: int = 0
    confusion: list = field(default_factory=list)  # rows true policy, columns predicted
    anticipation: dict = field(default_factory=dict)
    history: list = field(default_factory=list)  # [epoch, train_loss, val_loss, val_metric]

    def to_dict(self) -> dict:
        """Plain dict of the report."""
        return asdict(self)

    def summary(self) -> str:
        """Human-readable lines: sizes, accuracy or errors, confusion matrix, anticipation."""
        lines = [f"{self.kind}: {self.n_train} train / {self.n_val} val windows "
                 f"({self.n_train_episodes}/{self.n_val_episodes} episodes), context={self.use_context}, "
                 f"best epoch {self.best_epoch}/{self.epochs_run}, val loss {self.val_loss:.4f}"]
        if self.kind == "policy":
            lines.append(f"val top-1 accuracy {self.val_accuracy:.4f} (player car {self.val_accuracy_player:.4f})")
            lines.append("confusion (rows true, cols pred): " + " ".join(p.name[:6].ljust(6) for p in Policy))
            for p, row in zip(Policy, self.confusion):
                lines.append(f"  {p.name:<18}" + " ".join(f"{v:6d}" for v in row))
            for name, a in self.anticipation.items():
                lines.append(f"anticipation {name}: {a}")
        else:
            lines.append(f"val ADE {self.val_ade:.3f} m, FDE {self.val_fde:.3f} m")
            if self.val_min_fde == self.val_min_fde:
                lines.append(f"val minADE {self.val_min_ade:.3f} m, minFDE {self.val_min_fde:.3f} m (over the modes)")
        return "\n".join(lines)


def confusion_matrix(true: np.ndarray, pred: np.ndarray) -> np.ndarray:
    """(6, 6) counts, rows true policy, columns predicted."""
    return np.bincount(true * N_POLICIES + pred, minlength=N_POLICIES**2).reshape(N_POLICIES, N_POLICIES)


def anticipation_times(samples: Samples, pred: np.ndarray, dt: float = FRAME_DT) -> dict:
    """How early the top-1 prediction settles on each turn / lane-change maneuver.

    A maneuver is a run of consecutive windows of one track labelled with it (label onset a, last
    frame b). Its event frame m is the first frame in (a, b] whose lane id differs from the lane at a
    (entering the intersection connector for a turn, crossing into the target lane for a lane change:
    with `sim.labels`, the label starts up to 4 s before it). The detection frame k is the start of
    the last unbroken stretch of top-1 == maneuver that reaches frame m - 1 (b for runs without a
    lane switch); the maneuver is missed when the prediction there is another policy. Reported per
    maneuver and over all: `runs`, `with_event`, `detected`, `before_event_s` = mean (m - k) dt over
    detected runs with an event, and `after_onset_s` = mean (k - a) dt over detected runs (negative:
    before the label onset).

    Args:
        samples: windows with labels, episode, agent, frame and lane arrays.
        pred: (N,) top-1 predicted policy per window.
        dt: frame period [s].
    """
    res: dict[str, dict[str, list]] = {p.name: {"before": [], "onset": [], "runs": []} for p in MANEUVERS}
    order = np.lexsort((samples.frame, samples.agent, samples.episode))
    ep, ag, fr = samples.episode[order], samples.agent[order], samples.frame[order]
    lab, lane, pr = samples.labels[order], samples.lane[order], pred[order]
    other = np.r_[True, (ep[1:] != ep[:-1]) | (ag[1:] != ag[:-1])]
    new_track = other | (np.r_[0, np.diff(fr)] != _stride(fr, other))
    run_start = new_track | (lab != np.r_[-1, lab[:-1]])
    starts = np.flatnonzero(run_start)
    ends = np.r_[starts[1:], len(lab)] - 1
    track_id = np.cumsum(new_track)
    for a, b in zip(starts, ends):
        pol = Policy(int(lab[a]))
        if pol not in MANEUVERS:
            continue
        sw = np.flatnonzero((lane[a + 1 : b + 1] != lane[a]) & (lane[a + 1 : b + 1] != -1))
        m = a + 1 + int(sw[0]) if len(sw) else None
        last = b if m is None else m - 1
        r = res[pol.name]
        r["runs"].append(m is not None)
        if pr[last] != pol:
            continue
        k = last
        while k - 1 >= 0 and track_id[k - 1] == track_id[a] and pr[k - 1] == pol:
            k -= 1
        if m is not None:
            r["before"].append((fr[m] - fr[k]) * dt)
        r["onset"].append((fr[k] - fr[a]) * dt)
    out = {}
    tot: dict[str, list] = {"before": [], "onset": [], "runs": []}
    for name, r in res.items():
        out[name] = _anticipation_entry(r)
        for key in tot:
            tot[key] += r[key]
    out["all"] = _anticipation_entry(tot)
    return out


def _stride(fr: np.ndarray, new_track: np.ndarray) -> int:
    """The common frame step between consecutive windows of a track (1 for stride-1 samples)."""
    steps = np.diff(fr)[~new_track[1:]]
    return int(steps.min()) if len(steps) else 1


def _anticipation_entry(r: dict) -> dict:
    return {"runs": len(r["runs"]), "with_event": int(sum(r["runs"])), "detected": len(r["onset"]),
            "before_event_s": float(np.mean(r["before"])) if r["before"] else float("nan"),
            "after_onset_s": float(np.mean(r["onset"])) if r["onset"] else float("nan")}


def _batches(n: int, batch: int, rng: np.random.Generator):
    idx = rng.permutation(n)
    return [idx[i : i + batch] for i in range(0, n, batch)]


def _class_weights(labels: np.ndarray, how: str) -> torch.Tensor:
    counts = np.bincount(labels, minlength=N_POLICIES).astype(float)
    if how == "none":
        return torch.ones(N_POLICIES)
    w = np.where(counts > 0, 1.0 / np.sqrt(np.maximum(counts, 1.0)), 0.0)
    w *= (counts > 0).sum() / w.sum()
    return torch.as_tensor(w, dtype=torch.float32)


EpochFn = Callable[[str, int, int, dict], None]  # (label, epoch, most epochs, {"train", "val", "metric"})


def _fit(model, loss_fn: Callable, metric_fn: Callable, x_tr, y_tr, x_va, y_va, cfg: TrainConfig, label: str,
         select: Callable[[float, float], float], on_epoch: EpochFn | None = None):
    """Adam with early stopping on `select(val_loss, val_metric)` (lower is better); `on_epoch` after each epoch.

    Returns:
        (best model, history rows [epoch, train loss, val loss, val metric], best epoch, epochs run).
    """
    threads = torch.get_num_threads()
    torch.set_num_threads(cfg.threads)
    try:
        return _fit_loop(model, loss_fn, metric_fn, x_tr, y_tr, x_va, y_va, cfg, label, select, on_epoch)
    finally:
        torch.set_num_threads(threads)


def _fit_loop(model, loss_fn, metric_fn, x_tr, y_tr, x_va, y_va, cfg: TrainConfig, label: str, select, on_epoch):
    opt = torch.optim.Adam(model.parameters(), lr=cfg.lr, weight_decay=cfg.weight_decay)
    rng = np.random.default_rng(cfg.seed)
    best, best_loss, best_epoch, bad, history = copy.deepcopy(model.state_dict()), float("inf"), 0, 0, []
    epoch = 0
    for epoch in range(1, cfg.epochs + 1):
        model.train()
        tot = 0.0
        for idx in _batches(len(x_tr), cfg.batch_size, rng):
            ti = torch.from_numpy(idx)
            opt.zero_grad()
            loss = loss_fn(model(x_tr[ti]), y_tr[ti])
            loss.backward()
            torch.nn.utils.clip_grad_norm_(model.parameters(), 5.0)
            opt.step()
            tot += float(loss.detach()) * len(idx)
        model.eval()
        with torch.no_grad():
            out = torch.cat([model(x_va[i : i + 4096]) for i in range(0, len(x_va), 4096)])
            val_loss, metric = float(loss_fn(out, y_va)), metric_fn(out, y_va)
        history.append([epoch, tot / len(x_tr), val_loss, metric])
        if on_epoch is not None:
            on_epoch(label, epoch, cfg.epochs, {"train": tot / len(x_tr), "val": val_loss, "metric": metric})
        score = select(val_loss, metric)
        if score < best_loss - 1e-6:
            best, best_loss, best_epoch, bad = copy.deepcopy(model.state_dict()), score, epoch, 0
        else:
            bad += 1
            if bad >= cfg.patience:
                break
    model.load_state_dict(best)
    return model.eval(), history, best_epoch, epoch


def fit_policy(train: Samples, val: Samples, cfg: TrainConfig = TrainConfig(),
               on_epoch: EpochFn | None = None) -> tuple[PolicyNet, TrainReport]:
    """Train a PolicyNet on `train`, early-stopped on `val` (pure: no file I/O)."""
    if len(train) == 0 or len(val) == 0:
        raise ValueError(f"{len(train)} training and {len(val)} validation windows; expected both > 0")
    torch.manual_seed(cfg.seed)
    net = PolicyNet(train.features.shape[-1], cfg.hidden, cfg.layers, train.features.shape[1], train.has_context,
                    cfg.dropout)
    net.set_normalisation(train.features)
    nll = torch.nn.NLLLoss(weight=_class_weights(train.labels, cfg.class_weighting))

    def acc(out, y):
        return float((out.argmax(1) == y).float().mean())

    x_tr, y_tr = torch.from_numpy(train.features), torch.from_numpy(train.labels)
    x_va, y_va = torch.from_numpy(val.features), torch.from_numpy(val.labels)
    # Select on validation accuracy (the goal): the NLL of an over-confident net rises while accuracy still improves.
    net, hist, best_epoch, run = _fit(net, nll, acc, x_tr, y_tr, x_va, y_va, cfg, "policy", lambda loss, a: -a, on_epoch)
    with torch.no_grad():
        out = torch.cat([net(x_va[i : i + 4096]) for i in range(0, len(x_va), 4096)])
    pred = out.argmax(1).numpy()
    report = TrainReport(
        "policy", len(train), len(val), len(np.unique(train.episode)), len(np.unique(val.episode)),
        train.has_context, run, best_epoch, float(nll(out, y_va)), float((pred == val.labels).mean()),
        float((pred == val.labels)[val.agent == 0].mean()) if (val.agent == 0).any() else float("nan"),
        confusion=confusion_matrix(val.labels, pred).tolist(), anticipation=anticipation_times(val, pred),
        history=hist,
    )
    return net, report


class _AllHeads(torch.nn.Module):
    """The RNN's K modes and mode logits packed into one (B, D) tensor (for `_fit`'s batching)."""

    def __init__(self, net: RNNEncoderDecoder) -> None:
        super().__init__()
        self.net = net

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        _, modes, logits = self.net.forward_modes(x)
        return torch.cat([modes.flatten(1), logits], dim=1)


def unpack_heads(out: torch.Tensor, k: int, t: int) -> tuple[torch.Tensor, torch.Tensor]:
    """`_AllHeads` output (B, D) -> modes (B, k, t, 2), logits (B, k)."""
    return out[:, : 2 * t * k].view(out.shape[0], k, t, 2), out[:, 2 * t * k :]


def wta_loss(modes: torch.Tensor, logits: torch.Tensor, y: torch.Tensor) -> torch.Tensor:
    """Winner-takes-all MSE of the K modes (only the mode closest to the truth, by mean squared error over the
    horizon, learns) + cross-entropy of the mode logits towards that winner."""
    d = ((modes - y[:, None]) ** 2).mean(dim=(2, 3))  # (B, K)
    win = d.argmin(dim=1)
    return d.gather(1, win[:, None]).mean() + torch.nn.functional.cross_entropy(logits, win)


def fit_rnn(train: Samples, val: Samples, cfg: TrainConfig = TrainConfig(layers=1),
            on_epoch: EpochFn | None = None) -> tuple[RNNEncoderDecoder, TrainReport]:
    """Train the RNN encoder-decoder on local futures (MSE), early-stopped on `val` (pure: no file I/O).

    With `cfg.modes` = K a second stage follows: the trained encoder, decoder and top-1 head are frozen and the
    K-mode head and the mode logits learn on the decoder's states with `wta_loss` (early-stopped on its
    validation value, the "rnn modes" epochs of `on_epoch`). The top-1 head, the point forecast, is therefore
    exactly what the single-head training gives.
    """
    if len(train) == 0 or len(val) == 0:
        raise ValueError(f"{len(train)} training and {len(val)} validation windows; expected both > 0")
    train, val = train.kinematic_only(), val.kinematic_only()
    torch.manual_seed(cfg.seed)
    t, k = train.futures.shape[1], cfg.modes
    net = RNNEncoderDecoder(cfg.hidden, cfg.layers, train.features.shape[1], t, k, cfg.cv_residual)  # trunk first
    net.set_normalisation(train.features, train.futures)

    def mse(out, y):
        return torch.mean((out - y) ** 2)

    def ade(out, y):
        return float(torch.linalg.norm(out - y, dim=-1).mean())

    x_tr, y_tr = torch.from_numpy(train.features), torch.from_numpy(train.futures)
    x_va, y_va = torch.from_numpy(val.features), torch.from_numpy(val.futures)
    net, hist, best_epoch, run = _fit(net, mse, ade, x_tr, y_tr, x_va, y_va, cfg, "rnn", lambda loss, a: loss, on_epoch)
    extra: dict = {}
    if k:
        heads = [*net.modes_out.parameters(), *net.mode_logits.parameters()]
        frozen = [q for q in net.parameters() if all(q is not h for h in heads)]
        for q in frozen:
            q.requires_grad_(False)

        def head_loss(out, y):
            return wta_loss(*unpack_heads(out, k, t), y)

        def min_ade(out, y):
            return float(torch.linalg.norm(unpack_heads(out, k, t)[0] - y[:, None], dim=-1).mean(2).min(1).values.mean())

        model, mhist, mbest, mrun = _fit(_AllHeads(net), head_loss, min_ade, x_tr, y_tr, x_va, y_va, cfg, "rnn modes",
                                         lambda loss, a: loss, on_epoch)
        for q in frozen:
            q.requires_grad_(True)
        with torch.no_grad():
            modes = torch.cat([unpack_heads(model(x_va[i : i + 4096]), k, t)[0] for i in range(0, len(x_va), 4096)])
        dm = torch.linalg.norm(modes - y_va[:, None], dim=-1)  # (B, K, t)
        extra = {"val_min_ade": float(dm.mean(2).min(1).values.mean()),
                 "val_min_fde": float(dm[:, :, -1].min(1).values.mean()), "mode_history": mhist,
                 "mode_best_epoch": mbest, "mode_epochs_run": mrun}
    with torch.no_grad():
        out = torch.cat([net(x_va[i : i + 4096]) for i in range(0, len(x_va), 4096)])
    err = torch.linalg.norm(out - y_va, dim=-1)
    report = TrainReport("rnn", len(train), len(val), len(np.unique(train.episode)), len(np.unique(val.episode)),
                         False, run, best_epoch, float(mse(out, y_va)), val_ade=float(err.mean()),
                         val_fde=float(err[:, -1].mean()), history=hist, **extra)
    return net, report


# Time-step augmentation of the training windows: each track is detected every k frames (0.1 s, or 0.2 s /
# 0.5 s as in real recordings, `predictor.dataset.build_samples`); validation keeps the online 0.1 s sensor.
TRAIN_SENSOR_PERIODS = (1, 1, 2, 5)
# Map-offset augmentation of the training windows' lane offset [m] (`build_samples(lane_offset_sigma=)`): the
# scripted drivers hold the lane centre within 0.1 m; human drivers' lateral position varies by about 0.2-0.4 m
# (the standard deviation of lane position of driving studies) and maps are off by decimetres.
TRAIN_LANE_OFFSET_M = 0.3


def _load_split(data_dir, obs_frames: int, seed: int, val_fraction: float, stride: int,
                lanemap_fn: LanemapFn | None, sensor_noise: bool = True) -> tuple[Samples, Samples]:
    eps = [load_episode(p) for p in episode_paths(data_dir)]
    tr, va = split_episodes(eps, val_fraction, seed)
    noise = SENSOR_NOISE if sensor_noise else None
    return (build_samples(tr, obs_frames, stride=stride, lanemap_fn=lanemap_fn, sensor=noise, noise_seed=seed,
                          sensor_periods=TRAIN_SENSOR_PERIODS, lane_offset_sigma=TRAIN_LANE_OFFSET_M),
            build_samples(va, obs_frames, stride=1, lanemap_fn=lanemap_fn, sensor=noise, noise_seed=seed + 1))


def train_policy(data_dir: str | Path, epochs: int = 30, seed: int = 0, obs_frames: int = 40,
                 use_context: bool = False, lanemap_fn: LanemapFn | None = None, val_fraction: float = 0.2,
                 stride: int = 1, on_epoch: EpochFn | None = None, sensor_noise: bool = True,
                 **cfg) -> tuple[dict, TrainReport]:
    """Load `episode_*.npz` from `data_dir`, split by episode, train the policy network.

    Returns:
        (the checkpoint dict, with the report's plain values in its `extra`, for `torch.save`; the report).

    Args:
        data_dir: folder of episode files.
        epochs: the most epochs (early stopping may end sooner).
        seed: seeds the split, the initial weights and the batch order.
        obs_frames: T_obs, frames per window.
        use_context: add the map context (needs `lanemap_fn`, which maps an episode's meta to its LaneMap).
        val_fraction: share of episodes held out for validation (and the reported metrics).
        stride: frames between training windows (validation always uses every frame).
        sensor_noise: train on what the online predictor sees (SENSOR_NOISE detections through the tracking
            filter, `predictor.dataset.build_samples`); off: on the exact recorded states.
        **cfg: further TrainConfig fields (batch_size, lr, patience, hidden, layers, class_weighting, dropout,
            weight_decay, progress, threads); lr and dropout default to POLICY_DEFAULTS.
    """
    if use_context and lanemap_fn is None:
        raise ValueError("use_context = True needs a lanemap_fn (episode meta -> LaneMap)")
    tr, va = _load_split(data_dir, obs_frames, seed, val_fraction, stride, lanemap_fn if use_context else None,
                         sensor_noise)
    if use_context and not tr.has_context:
        raise ValueError("use_context = True but some episode has no map (lanemap_fn returned None)")
    net, report = fit_policy(tr, va, TrainConfig(epochs=epochs, seed=seed, **{**POLICY_DEFAULTS, **cfg}), on_epoch)
    ckpt = net.checkpoint({"report": report.to_dict()})
    ckpt["config"]["max_speed"] = max_speed(tr)
    return ckpt, report


def max_speed(data) -> float:
    """The fastest speed [m/s] in a training set's windows: the network's trained range (`config["max_speed"]`)."""
    return float(np.max(data.features[:, :, KINEMATIC_FEATURES.index("v")]))


def train_rnn(data_dir: str | Path, epochs: int = 30, seed: int = 0, obs_frames: int = 40,
              val_fraction: float = 0.2, stride: int = 1, on_epoch: EpochFn | None = None,
              sensor_noise: bool = True, **cfg) -> tuple[dict, TrainReport]:
    """As `train_policy`, for the RNN encoder-decoder baseline (kinematic features only, 1 GRU layer and
    6 modes by default)."""
    tr, va = _load_split(data_dir, obs_frames, seed, val_fraction, stride, None, sensor_noise)
    net, report = fit_rnn(tr, va, TrainConfig(epochs=epochs, seed=seed, **{"layers": 1, "modes": 6, **cfg}), on_epoch)
    ckpt = net.checkpoint({"report": report.to_dict()})
    ckpt["config"]["max_speed"] = max_speed(tr)
    return ckpt, report
