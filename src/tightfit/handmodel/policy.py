"""The learned, object-agnostic model g: desired object rotation rate -> actuation velocity.

g maps (Xdot_x, Xdot_y), the desired angular velocity of the object frame X about its own x and y
axes (rad/s), to a_dot in R^3 (rad/s of the three actuators), the inverse of the equilibrium
model's transitions. It takes no object information. Trained with PyTorch; prediction runs the
same weights through a few numpy matrix products (microseconds, no torch call per step).

Weights file: a torch-saved dict {"format": FORMAT, "arch": {"hidden": [...]}, "state_dict":
..., "x_scale": (2,), "y_scale": (3,)}. Anything else is refused with WeightsMismatchError.
"""
from __future__ import annotations

import pathlib
import time
from dataclasses import asdict, dataclass, field

import numpy as np
from numpy.typing import ArrayLike, NDArray

from tightfit.assets import weights_path
from tightfit.errors import TightfitError

FORMAT = "tightfit.handmodel.g/1"
DEFAULT_WEIGHTS = weights_path("handmodel", "g.pt")


class WeightsMismatchError(TightfitError, ValueError):
    """A weights file that is not a g network of the expected format and shape."""


class InvalidVelocityError(TightfitError, ValueError):
    """A desired velocity that is not two finite numbers (rad/s)."""


@dataclass(frozen=True)
class TrainConfig:
    hidden: tuple[int, ...] = (64, 64)
    epochs: int = 60
    batch: int = 1024
    lr: float = 3e-3
    weight_decay: float = 1e-5
    val_fraction: float = 0.1
    seed: int = 0
    threads: int = 1  # a tiny net: on 2 shared cores a second thread made epochs ~30x slower


def build_net(hidden: tuple[int, ...] | list[int]):
    import torch

    layers: list = []
    n_in = 2
    for h in hidden:
        layers += [torch.nn.Linear(n_in, int(h)), torch.nn.Tanh()]
        n_in = int(h)
    layers.append(torch.nn.Linear(n_in, 3))
    return torch.nn.Sequential(*layers)


def _check_velocity(omega_xy: ArrayLike) -> NDArray[np.float64]:
    w = np.asarray(omega_xy, dtype=float)
    if w.shape[-1:] != (2,):
        raise InvalidVelocityError(f"desired velocity must be (Xdot_x, Xdot_y) in rad/s, got shape {w.shape}")
    if not np.all(np.isfinite(w)):
        raise InvalidVelocityError(f"desired velocity must be finite (rad/s), got {omega_xy!r}")
    return w


class HandPolicy:
    """g: (Xdot_x, Xdot_y) (rad/s, object frame X) -> a_dot (rad/s, 3 actuators)."""

    def __init__(self, layers: list[tuple[NDArray, NDArray]], x_scale: NDArray, y_scale: NDArray,
                 meta: dict | None = None) -> None:
        self._layers = [(np.ascontiguousarray(W), b) for W, b in layers]
        self.x_scale = np.asarray(x_scale, dtype=float)
        self.y_scale = np.asarray(y_scale, dtype=float)
        self.meta = meta or {}

    def __call__(self, omega_xy: ArrayLike) -> NDArray[np.float64]:
        """a_dot for one desired velocity (2,) or a batch (n, 2)."""
        h = _check_velocity(omega_xy) / self.x_scale
        last = len(self._layers) - 1
        for k, (W, b) in enumerate(self._layers):
            h = h @ W + b
            if k < last:
                h = np.tanh(h)
        return h * self.y_scale

    @classmethod
    def load(cls, path: str | pathlib.Path = DEFAULT_WEIGHTS) -> "HandPolicy":
        import torch

        path = pathlib.Path(path)
        if not path.exists():
            raise FileNotFoundError(f"no weights at {path}: run `tightfit hand train` first")
        try:
            blob = torch.load(path, map_location="cpu", weights_only=True)
        except Exception as err:  # not a torch file, or a pickled object we will not load
            raise WeightsMismatchError(f"{path} is not a g weights file ({type(err).__name__}: {err})") from None
        if not isinstance(blob, dict) or blob.get("format") != FORMAT:
            fmt = blob.get("format") if isinstance(blob, dict) else type(blob).__name__
            raise WeightsMismatchError(f"{path}: format {fmt!r}, expected {FORMAT!r}")
        hidden = list(blob["arch"]["hidden"])
        net = build_net(hidden)
        try:
            net.load_state_dict(blob["state_dict"])
        except RuntimeError as err:
            raise WeightsMismatchError(f"{path}: weights do not fit a 2 -> {hidden} -> 3 network: {err}") from None
        return cls.from_torch(net, blob["x_scale"], blob["y_scale"], dict(blob.get("meta", {})))

    @classmethod
    def from_torch(cls, net, x_scale, y_scale, meta: dict | None = None) -> "HandPolicy":
        import torch

        lin = [m for m in net if isinstance(m, torch.nn.Linear)]
        layers = [(m.weight.detach().numpy().T.astype(float), m.bias.detach().numpy().astype(float)) for m in lin]
        return cls(layers, np.asarray(x_scale, dtype=float), np.asarray(y_scale, dtype=float), meta)


def training_arrays(data: dict[str, NDArray]) -> tuple[NDArray, NDArray]:
    """(inputs (n, 2): Xdot_x, Xdot_y in rad/s; targets (n, 3): a_dot in rad/s)."""
    return data["Xdot"][:, 3:5].astype(np.float32), data["a_dot"].astype(np.float32)


def train(data: dict[str, NDArray], cfg: TrainConfig, out_path: pathlib.Path, progress: bool = True) -> dict:
    """Fit g on transition data; writes the weights file; returns facts for the manifest."""
    import torch
    from tqdm import tqdm

    torch.manual_seed(cfg.seed)
    torch.set_num_threads(cfg.threads)
    x, y = training_arrays(data)
    rng = np.random.default_rng(cfg.seed)
    # Hold out whole triangles: validation is on grasps the fit never saw.
    tri = data["triangle_id"]
    ids = np.unique(tri)
    val_ids = rng.choice(ids, size=max(1, int(round(cfg.val_fraction * len(ids)))), replace=False)
    val = np.isin(tri, val_ids)
    x_scale = x[~val].std(axis=0)
    y_scale = y[~val].std(axis=0)
    xt = torch.from_numpy(x[~val] / x_scale)
    yt = torch.from_numpy(y[~val] / y_scale)
    xv = torch.from_numpy(x[val] / x_scale)
    yv = torch.from_numpy(y[val] / y_scale)
    net = build_net(cfg.hidden)
    opt = torch.optim.Adam(net.parameters(), lr=cfg.lr, weight_decay=cfg.weight_decay)
    sched = torch.optim.lr_scheduler.CosineAnnealingLR(opt, T_max=cfg.epochs)
    t0 = time.perf_counter()
    history = []
    for epoch in tqdm(range(cfg.epochs), disable=not progress, desc="train g"):
        perm = torch.randperm(len(xt))
        net.train()
        for k in range(0, len(xt), cfg.batch):
            idx = perm[k:k + cfg.batch]
            loss = torch.mean((net(xt[idx]) - yt[idx]) ** 2)
            opt.zero_grad()
            loss.backward()
            opt.step()
        sched.step()
        net.eval()
        with torch.no_grad():
            history.append(float(torch.mean((net(xv) - yv) ** 2)))
    seconds = time.perf_counter() - t0
    with torch.no_grad():
        train_mse = float(torch.mean((net(xt) - yt) ** 2))
    meta = {"train_config": asdict(cfg), "samples_train": int((~val).sum()), "samples_val": int(val.sum()),
            "val_triangles": sorted(int(v) for v in val_ids), "val_mse_normalised": history[-1],
            "train_mse_normalised": train_mse, "seconds": seconds}
    out_path = pathlib.Path(out_path)
    out_path.parent.mkdir(parents=True, exist_ok=True)
    torch.save({"format": FORMAT, "arch": {"hidden": list(cfg.hidden)}, "state_dict": net.state_dict(),
                "x_scale": x_scale.astype(float).tolist(), "y_scale": y_scale.astype(float).tolist(), "meta": meta},
               out_path)
    return meta


def inference_ms(policy: HandPolicy, n: int = 2000) -> float:
    """Median time of one prediction (ms) at batch 1."""
    w = np.array([0.1, -0.05])
    times = []
    for _ in range(n):
        t = time.perf_counter()
        policy(w)
        times.append(time.perf_counter() - t)
    return float(np.median(times) * 1e3)
