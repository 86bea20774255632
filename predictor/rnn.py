"""The RNN encoder-decoder regression baseline ("rnn"): GRU encoder over the features, GRU decoder of 40 steps.

With `modes` = K > 0 the decoder also has a multi-head output of K trajectories and K mode logits (trained
with a winner-takes-all loss, `predictor.train.fit_rnn`); the single regression head stays the point
forecast (top-1), the K heads with the softmax of the logits are `Prediction.modes`.

With `cv_residual` (new networks; checkpoints without the config key have it off) every head predicts the
displacements relative to constant velocity along the current heading at the last observed speed: the network
learns how traffic departs from its own kinematics, and an input unlike the training data leaves it near
constant velocity rather than anywhere.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch
from torch import nn

from predictor.base import Modes, PredictContext, Prediction, SequentialPredictMany, check_horizon, validate_history
from predictor.features import KINEMATIC_FEATURES, N_KIN, to_world, window_features
from predictor.network import check_config, load_state, make_checkpoint, read_checkpoint, read_max_speed
from sim.types import FRAME_DT

RNN_KIND = "trajpred.rnn_encdec"
_V = KINEMATIC_FEATURES.index("v")


class RNNEncoderDecoder(nn.Module):
    """GRU encoder of the (T_obs, 7) kinematic features; a GRU decoder fed the encoding at each of
    `t_pred` steps emits per-step local displacements (dx, dy), summed into positions in the frame of
    the latest pose (as the encoder-decoder of DESIRE, Lee et al. 2017, without its sampling stage).
    `modes` > 0 adds the K-trajectory head on the same decoder states and the mode logits on the encoding."""

    def __init__(self, hidden: int = 64, layers: int = 1, t_obs: int = 40, t_pred: int = 40, modes: int = 0,
                 cv_residual: bool = True):
        super().__init__()
        for name, val in (("hidden", hidden), ("layers", layers), ("t_obs", t_obs), ("t_pred", t_pred)):
            if int(val) != val or val < 1:
                raise ValueError(f"RNNEncoderDecoder {name} = {val!r}; expected a positive integer")
        if isinstance(modes, bool) or int(modes) != modes or not 0 <= modes <= 16:
            raise ValueError(f"RNNEncoderDecoder modes = {modes!r}; expected an integer in 0..16")
        if not isinstance(cv_residual, bool):
            raise ValueError(f"RNNEncoderDecoder cv_residual = {cv_residual!r}; expected a bool")
        self.config = {"in_dim": N_KIN, "hidden": hidden, "layers": layers, "t_obs": t_obs, "t_pred": t_pred,
                       "modes": int(modes), "cv_residual": cv_residual}
        self.encoder = nn.GRU(N_KIN, hidden, num_layers=layers, batch_first=True)
        self.decoder = nn.GRU(hidden, hidden, batch_first=True)
        self.out = nn.Linear(hidden, 2)
        if modes:
            self.modes_out = nn.Linear(hidden, 2 * modes)
            self.mode_logits = nn.Linear(hidden, modes)
        self.register_buffer("feat_mean", torch.zeros(N_KIN))
        self.register_buffer("feat_std", torch.ones(N_KIN))
        self.register_buffer("step_scale", torch.ones(2))

    def cv_base(self, x: torch.Tensor | np.ndarray):
        """(B, t_pred, 2) [m] the constant-velocity displacements the heads are relative to (zero without
        `cv_residual`): the last observed speed along the latest heading (+x), one FRAME_DT per step."""
        t = self.config["t_pred"]
        if isinstance(x, np.ndarray):
            return self.cv_base(torch.from_numpy(np.ascontiguousarray(x, dtype=np.float32))).numpy()
        base = x.new_zeros((x.shape[0], t, 2))
        if self.config["cv_residual"]:
            base[..., 0] = x[:, -1, _V:_V + 1] * (FRAME_DT * torch.arange(1, t + 1, dtype=x.dtype, device=x.device))
        return base

    def set_normalisation(self, features: np.ndarray, futures: np.ndarray) -> None:
        """Fit input mean/std on (N, T, 7) features and the step scale on (N, t_pred, 2) local futures (less the
        constant-velocity base)."""
        flat = torch.as_tensor(features.reshape(-1, N_KIN), dtype=torch.float32)
        self.feat_mean.copy_(flat.mean(0))
        self.feat_std.copy_(flat.std(0).clamp_min(1e-3))
        futures = futures - self.cv_base(features)
        steps = np.diff(futures, axis=1, prepend=np.zeros_like(futures[:, :1]))
        self.step_scale.copy_(torch.as_tensor(np.abs(steps).reshape(-1, 2).mean(0) + 1e-2, dtype=torch.float32))

    def _decode(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        _, h = self.encoder((x - self.feat_mean) / self.feat_std)
        z = h[-1]
        out, _ = self.decoder(z.unsqueeze(1).expand(-1, self.config["t_pred"], -1).contiguous(), z.unsqueeze(0))
        return z, out

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """(B, T, 7) features -> (B, t_pred, 2) [m] future positions in the latest pose's frame."""
        return torch.cumsum(self.out(self._decode(x)[1]) * self.step_scale, dim=1) + self.cv_base(x)

    def forward_modes(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """(B, T, 7) features -> top-1 (B, t_pred, 2) [m], modes (B, K, t_pred, 2) [m], mode logits (B, K)."""
        k = self.config["modes"]
        if not k:
            raise ValueError("RNNEncoderDecoder.forward_modes: this network has modes = 0 (no multi-head decoder)")
        z, out = self._decode(x)
        base = self.cv_base(x)
        top = torch.cumsum(self.out(out) * self.step_scale, dim=1) + base
        b, t, _ = out.shape
        steps = self.modes_out(out).view(b, t, k, 2).permute(0, 2, 1, 3) * self.step_scale
        return top, torch.cumsum(steps, dim=2) + base[:, None], self.mode_logits(z)

    def checkpoint(self, extra: dict | None = None) -> dict:
        """A plain-dict checkpoint (tensors, ints, floats, strings, lists) for torch.save."""
        return make_checkpoint(RNN_KIND, self, dict(self.config, feature_names=list(KINEMATIC_FEATURES)), extra)


def rnn_from_checkpoint(ckpt: dict, source: str = "<dict>") -> RNNEncoderDecoder:
    """Rebuild the RNN baseline (eval mode) from a checkpoint dict; ValueError names the source and field."""
    cfg = check_config(ckpt, RNN_KIND, {"in_dim": int, "hidden": int, "layers": int, "t_obs": int, "t_pred": int},
                       source)
    if cfg["in_dim"] != N_KIN:
        raise ValueError(f"checkpoint {source}: config field 'in_dim' = {cfg['in_dim']}; expected {N_KIN}")
    modes = cfg.get("modes", 0)  # checkpoints before the multi-head decoder have none
    if not isinstance(modes, int) or isinstance(modes, bool):
        raise ValueError(f"checkpoint {source}: config field 'modes' = {modes!r}; expected int")
    residual = cfg.get("cv_residual", False)  # checkpoints before the constant-velocity base have none
    if not isinstance(residual, bool):
        raise ValueError(f"checkpoint {source}: config field 'cv_residual' = {residual!r}; expected a bool")
    try:
        net = RNNEncoderDecoder(cfg["hidden"], cfg["layers"], cfg["t_obs"], cfg["t_pred"], modes, residual)
    except ValueError as exc:
        raise ValueError(f"checkpoint {source}: config {exc}") from None
    load_state(net, ckpt["state_dict"], source)
    read_max_speed(cfg, net, source)
    return net.eval()


def load_rnn(path: str | Path) -> RNNEncoderDecoder:
    """Load an RNN baseline checkpoint file written by `trajpred train rnn`."""
    return rnn_from_checkpoint(read_checkpoint(path), str(path))


SPEED_REF = 16.0  # [m/s] about the fastest speeds of the simulated training towns (checkpoints without `max_speed`)


class RNNPredictor(SequentialPredictMany):
    """Predictor "rnn": the encoder-decoder's local displacements mapped to the world frame.

    Horizons beyond the trained `t_pred` continue the last predicted step at constant velocity. A history
    faster than the training speeds (above SPEED_REF) is shrunk about its last pose by k = SPEED_REF / v_max
    before the network and the prediction grown back by 1 / k: at the same time stamps this scales speeds
    and accelerations by k and curvature by 1 / k (kinematic similarity), so a 35 m/s highway car is
    predicted as a 16 m/s town car on a wider road, not extrapolated outside the trained range. A checkpoint
    that states its training range (`config["max_speed"]`, from `trajpred train rnn`) uses that instead.
    """

    name = "rnn"

    def __init__(self, checkpoint: str | Path | dict | RNNEncoderDecoder):
        if isinstance(checkpoint, RNNEncoderDecoder):
            self.net = checkpoint.eval()
        elif isinstance(checkpoint, dict):
            self.net = rnn_from_checkpoint(checkpoint)
        else:
            self.net = load_rnn(checkpoint)
        self.speed_ref = float(self.net.config.get("max_speed", SPEED_REF))  # [m/s] faster histories are shrunk

    def inputs(self, history: np.ndarray) -> tuple[np.ndarray, float]:
        """The network's features (T, 7) of a (T, 4) history and the shrink k (<= 1) they were made with: a history
        faster than `speed_ref` is shrunk about its last pose, and the network's local output is grown by 1 / k."""
        h = np.asarray(history, dtype=float)
        k = min(1.0, self.speed_ref / max(float(np.max(h[:, 3])), 1e-6))
        hs = h.copy()
        hs[:, :2] = h[-1, :2] + k * (h[:, :2] - h[-1, :2])
        hs[:, 3] *= k
        return window_features(hs), k

    def predict(self, history: np.ndarray, horizon: int, ctx: PredictContext) -> Prediction:
        """Predict `horizon` world points from a (T_obs, 4) history."""
        horizon = check_horizon(horizon)
        h = validate_history(history)[-self.net.config["t_obs"] :]
        feats, k = self.inputs(h)
        x = torch.from_numpy(feats[None])
        modes = None
        with torch.inference_mode():
            if self.net.config.get("modes", 0):
                top, multi, logits = self.net.forward_modes(x)
                probs = torch.softmax(logits[0].double(), dim=0).numpy()
                pts = np.stack([to_world(_extend(m / k, horizon), h[-1, :3]) for m in multi[0].double().numpy()])
                modes = Modes(pts, probs / probs.sum())
                local = top[0].double().numpy() / k
            else:
                local = self.net(x)[0].double().numpy() / k
        return Prediction(self.name, to_world(_extend(local, horizon), h[-1, :3]), modes=modes)


def _extend(local: np.ndarray, horizon: int) -> np.ndarray:
    """The first `horizon` rows of (T, 2) points, continued at the last step's constant velocity beyond T."""
    if horizon > len(local):
        step = local[-1] - local[-2]
        local = np.concatenate([local, local[-1] + step * np.arange(1, horizon - len(local) + 1)[:, None]])
    return local[:horizon]
