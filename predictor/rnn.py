"""The RNN encoder-decoder regression baseline ("rnn"): GRU encoder over the features, GRU decoder of 40 steps."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch
from torch import nn

from predictor.base import PredictContext, Prediction, SequentialPredictMany, check_horizon, validate_history
from predictor.features import KINEMATIC_FEATURES, N_KIN, to_world, window_features
from predictor.network import check_config, load_state, make_checkpoint, read_checkpoint

RNN_KIND = "trajpred.rnn_encdec"


class RNNEncoderDecoder(nn.Module):
    """GRU encoder of the (T_obs, 7) kinematic features; a GRU decoder fed the encoding at each of
    `t_pred` steps emits per-step local displacements (dx, dy), summed into positions in the frame of
    the latest pose (as the encoder-decoder of DESIRE, Lee et al. 2017, without its sampling stage)."""

    def __init__(self, hidden: int = 64, layers: int = 1, t_obs: int = 40, t_pred: int = 40):
        super().__init__()
        for name, val in (("hidden", hidden), ("layers", layers), ("t_obs", t_obs), ("t_pred", t_pred)):
            if int(val) != val or val < 1:
                raise ValueError(f"RNNEncoderDecoder {name} = {val!r}; expected a positive integer")
        self.config = {"in_dim": N_KIN, "hidden": hidden, "layers": layers, "t_obs": t_obs, "t_pred": t_pred}
        self.encoder = nn.GRU(N_KIN, hidden, num_layers=layers, batch_first=True)
        self.decoder = nn.GRU(hidden, hidden, batch_first=True)
        self.out = nn.Linear(hidden, 2)
        self.register_buffer("feat_mean", torch.zeros(N_KIN))
        self.register_buffer("feat_std", torch.ones(N_KIN))
        self.register_buffer("step_scale", torch.ones(2))

    def set_normalisation(self, features: np.ndarray, futures: np.ndarray) -> None:
        """Fit input mean/std on (N, T, 7) features and the step scale on (N, t_pred, 2) local futures."""
        flat = torch.as_tensor(features.reshape(-1, N_KIN), dtype=torch.float32)
        self.feat_mean.copy_(flat.mean(0))
        self.feat_std.copy_(flat.std(0).clamp_min(1e-3))
        steps = np.diff(futures, axis=1, prepend=np.zeros_like(futures[:, :1]))
        self.step_scale.copy_(torch.as_tensor(np.abs(steps).reshape(-1, 2).mean(0) + 1e-2, dtype=torch.float32))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """(B, T, 7) features -> (B, t_pred, 2) [m] future positions in the latest pose's frame."""
        _, h = self.encoder((x - self.feat_mean) / self.feat_std)
        z = h[-1]
        out, _ = self.decoder(z.unsqueeze(1).expand(-1, self.config["t_pred"], -1).contiguous(), z.unsqueeze(0))
        return torch.cumsum(self.out(out) * self.step_scale, dim=1)

    def checkpoint(self, extra: dict | None = None) -> dict:
        """A plain-dict checkpoint (tensors, ints, floats, strings, lists) for torch.save."""
        return make_checkpoint(RNN_KIND, self, dict(self.config, feature_names=list(KINEMATIC_FEATURES)), extra)


def rnn_from_checkpoint(ckpt: dict, source: str = "<dict>") -> RNNEncoderDecoder:
    """Rebuild the RNN baseline (eval mode) from a checkpoint dict; ValueError names the source and field."""
    cfg = check_config(ckpt, RNN_KIND, {"in_dim": int, "hidden": int, "layers": int, "t_obs": int, "t_pred": int},
                       source)
    if cfg["in_dim"] != N_KIN:
        raise ValueError(f"checkpoint {source}: config field 'in_dim' = {cfg['in_dim']}; expected {N_KIN}")
    try:
        net = RNNEncoderDecoder(cfg["hidden"], cfg["layers"], cfg["t_obs"], cfg["t_pred"])
    except ValueError as exc:
        raise ValueError(f"checkpoint {source}: config {exc}") from None
    load_state(net, ckpt["state_dict"], source)
    return net.eval()


def load_rnn(path: str | Path) -> RNNEncoderDecoder:
    """Load an RNN baseline checkpoint file written by `trajpred train rnn`."""
    return rnn_from_checkpoint(read_checkpoint(path), str(path))


SPEED_REF = 16.0  # [m/s] about the fastest speeds of the simulated training towns


class RNNPredictor(SequentialPredictMany):
    """Predictor "rnn": the encoder-decoder's local displacements mapped to the world frame.

    Horizons beyond the trained `t_pred` continue the last predicted step at constant velocity. A history
    faster than the training speeds (above SPEED_REF) is shrunk about its last pose by k = SPEED_REF / v_max
    before the network and the prediction grown back by 1 / k: at the same time stamps this scales speeds
    and accelerations by k and curvature by 1 / k (kinematic similarity), so a 35 m/s highway car is
    predicted as a 16 m/s town car on a wider road, not extrapolated outside the trained range.
    """

    name = "rnn"

    def __init__(self, checkpoint: str | Path | dict | RNNEncoderDecoder):
        if isinstance(checkpoint, RNNEncoderDecoder):
            self.net = checkpoint.eval()
        elif isinstance(checkpoint, dict):
            self.net = rnn_from_checkpoint(checkpoint)
        else:
            self.net = load_rnn(checkpoint)

    def predict(self, history: np.ndarray, horizon: int, ctx: PredictContext) -> Prediction:
        """Predict `horizon` world points from a (T_obs, 4) history."""
        horizon = check_horizon(horizon)
        h = validate_history(history)[-self.net.config["t_obs"] :]
        k = min(1.0, SPEED_REF / max(float(np.max(h[:, 3])), 1e-6))
        hs = h.copy()
        hs[:, :2] = h[-1, :2] + k * (h[:, :2] - h[-1, :2])
        hs[:, 3] *= k
        x = torch.from_numpy(window_features(hs)[None])
        with torch.inference_mode():
            local = self.net(x)[0].double().numpy() / k
        if horizon > len(local):
            step = local[-1] - local[-2]
            local = np.concatenate([local, local[-1] + step * np.arange(1, horizon - len(local) + 1)[:, None]])
        return Prediction(self.name, to_world(local[:horizon], h[-1, :3]))
