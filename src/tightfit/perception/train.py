"""Training and offline evaluation of the TrackNet on synthetic shards.

Resumable: `out_dir/checkpoint.pt` holds the network, the optimiser, the step count and the
elapsed time; a restarted run continues from it. The learning rate follows a cosine over the
wall-clock budget, so an interrupted and resumed run follows the same schedule. Augmentations
touch the observed crop only (the prior is always a clean render, as at run time).
"""
from __future__ import annotations

import json
import math
import pathlib
import time
from dataclasses import asdict, dataclass

import numpy as np
import torch
import torch.nn.functional as F

from tightfit.perception.network import DEPTH_SCALE_M, MAX_ROT_RAD, MAX_TRANS_M, TrackNet, count_parameters, to_input

DEPTH_NOISE_M = 0.002  # default bound of the augmentation's depth noise std (m)


@dataclass(frozen=True)
class TrainConfig:
    data_dir: str = "data/tracker"
    out_dir: str = "data/tracker_run"
    max_minutes: float = 15.0
    max_steps: int = 100000
    batch_size: int = 64
    lr: float = 1e-3
    weight_decay: float = 1e-4
    width: int = 16
    inputs: str = "rgbd"  # or "depth" (network.INPUTS)
    depth_scale_m: float = DEPTH_SCALE_M  # the network's relative-depth unit (network.TrackNet)
    depth_noise_m: float = DEPTH_NOISE_M  # augmentation: Gaussian depth noise std drawn from [0, this]
    # The noise bound grows from a fifth of depth_noise_m to all of it over this fraction of the
    # budget (0: from the start). Depth-only, 10 mm scale, 40k pairs: with noise up to 0.4 mm the
    # held-out rotation error began to fall after ~2000 steps; with up to 2 mm, not in 3400.
    depth_noise_ramp: float = 0.0
    val_shards: int = 1  # the last shard(s) are held out
    log_every: int = 25
    checkpoint_every: int = 100
    seed: int = 0
    threads: int = 2


def load_shards(data_dir: str | pathlib.Path) -> list[pathlib.Path]:
    paths = sorted(pathlib.Path(data_dir).glob("shard_*.npz"))
    paths = [p for p in paths if ".tmp" not in p.name]
    if not paths:
        raise FileNotFoundError(f"no shards in {data_dir}: run `tightfit tracker generate` first")
    return paths


def _load(paths: list[pathlib.Path]) -> dict[str, np.ndarray]:
    """All shards in one set of arrays, filled in place (no second copy of 100k+ pairs)."""
    with np.load(paths[0]) as z:
        spec = {k: (z[k].shape[1:], z[k].dtype) for k in z.files}
    sizes = []
    for p in paths:
        with np.load(p) as z:
            sizes.append(len(z["dt"]))
    if "centre" not in spec:
        raise ValueError(f"{paths[0].parent} holds shards of the old format (rotation about the origin): "
                         f"regenerate them with `tightfit tracker generate`")
    out = {k: np.empty((sum(sizes), *shape), dtype) for k, (shape, dtype) in spec.items()}
    at = 0
    for p, n in zip(paths, sizes):
        with np.load(p) as z:
            for k in out:
                out[k][at:at + n] = z[k]
        at += n
    return out


def augment_observed(x: torch.Tensor, g: torch.Generator, depth_noise_m: float = DEPTH_NOISE_M) -> torch.Tensor:
    """HSV-like colour shift, Gaussian noise and blur on RGB; noise, holes, edge dropout on depth."""
    b = x.shape[0]
    rgb, d = x[:, :3] + 0.5, x[:, 3:4]

    def u(lo, hi, *shape):
        return lo + (hi - lo) * torch.rand(b, *shape, generator=g)

    # Value (brightness/contrast), saturation and a per-channel hue-ish gain.
    gray = rgb.mean(1, keepdim=True)
    rgb = gray + (rgb - gray) * u(0.6, 1.4, 1, 1, 1)
    rgb = rgb * u(0.8, 1.2, 3, 1, 1) * u(0.6, 1.4, 1, 1, 1) + u(-0.1, 0.1, 1, 1, 1)
    rgb = rgb + torch.randn(rgb.shape, generator=g) * u(0.0, 0.04, 1, 1, 1)
    blur = torch.rand(b, generator=g) < 0.4
    if blur.any():
        k = torch.tensor([1.0, 2.0, 1.0])
        k = (k[:, None] * k[None, :]) / 16.0
        w = k.expand(3, 1, 3, 3).contiguous()
        rgb[blur] = F.conv2d(rgb[blur], w, padding=1, groups=3)
    # Depth: Gaussian noise (std up to depth_noise_m), missing pixels, dropout at depth edges.
    valid = d != 0
    d = d + torch.randn(d.shape, generator=g) * u(0.0, depth_noise_m, 1, 1, 1) / DEPTH_SCALE_M
    gx = torch.zeros_like(d)
    gx[..., :, 1:] = (d[..., :, 1:] - d[..., :, :-1]).abs()
    gx[..., 1:, :] = torch.maximum(gx[..., 1:, :], (d[..., 1:, :] - d[..., :-1, :]).abs())
    edge = gx > (0.01 / DEPTH_SCALE_M)
    drop = (torch.rand(d.shape, generator=g) < u(0.0, 0.1, 1, 1, 1)) | \
           (edge & (torch.rand(d.shape, generator=g) < 0.6))
    d = torch.where(valid & ~drop, d, torch.zeros_like(d))
    return torch.cat([rgb.clamp(0, 1) - 0.5, d], dim=1)


def _batch(data: dict, idx: np.ndarray, g: torch.Generator | None, depth_noise_m: float = DEPTH_NOISE_M):
    prior = to_input(data["prior_rgb"][idx], data["prior_depth"][idx])
    obs = to_input(data["obs_rgb"][idx], data["obs_depth"][idx])
    if g is not None:
        obs = augment_observed(obs, g, depth_noise_m)
    t = torch.as_tensor(data["dt"][idx]) / MAX_TRANS_M
    r = torch.as_tensor(data["dw"][idx]) / MAX_ROT_RAD
    return prior, obs, t.clamp(-0.99, 0.99), r.clamp(-0.99, 0.99)


def _val_errors(net: TrackNet, val: dict, n: int = 512) -> dict[str, float]:
    net.eval()
    idx = np.arange(min(n, len(val["dt"])))
    with torch.inference_mode():
        prior, obs, t, r = _batch(val, idx, None)
        pt, pr = net(prior, obs)
    net.train()
    et = ((pt - t) * MAX_TRANS_M).norm(dim=1).numpy() * 1e3
    er = np.degrees(((pr - r) * MAX_ROT_RAD).norm(dim=1).numpy())
    e0t = (t * MAX_TRANS_M).norm(dim=1).numpy() * 1e3
    e0r = np.degrees((r * MAX_ROT_RAD).norm(dim=1).numpy())
    return {"val_trans_median_mm": float(np.median(et)), "val_rot_median_deg": float(np.median(er)),
            "val_trans_mean_mm": float(et.mean()), "val_rot_mean_deg": float(er.mean()),
            "val_prior_trans_median_mm": float(np.median(e0t)), "val_prior_rot_median_deg": float(np.median(e0r))}


def train(cfg: TrainConfig, export_dir: str | pathlib.Path | None = None, progress: bool = True) -> dict:
    """Train (or resume) and return a summary; with export_dir also write weights + manifest."""
    from tqdm import tqdm

    torch.set_num_threads(cfg.threads)
    out = pathlib.Path(cfg.out_dir)
    out.mkdir(parents=True, exist_ok=True)
    paths = load_shards(cfg.data_dir)
    if len(paths) <= cfg.val_shards:
        raise ValueError(f"need more than {cfg.val_shards} shards, found {len(paths)}")
    train_data, val_data = _load(paths[:-cfg.val_shards]), _load(paths[-cfg.val_shards:])
    n_train = len(train_data["dt"])
    net = TrackNet(width=cfg.width, inputs=cfg.inputs, depth_scale_m=cfg.depth_scale_m)
    opt = torch.optim.AdamW(net.parameters(), lr=cfg.lr, weight_decay=cfg.weight_decay)
    step, elapsed = 0, 0.0
    ckpt = out / "checkpoint.pt"
    g = torch.Generator().manual_seed(cfg.seed)
    rng = np.random.default_rng(cfg.seed)
    if ckpt.exists():
        state = torch.load(ckpt, weights_only=False)
        net.load_state_dict(state["net"])
        opt.load_state_dict(state["opt"])
        step, elapsed = state["step"], state["elapsed_s"]
        g.manual_seed(cfg.seed + step)
        rng = np.random.default_rng([cfg.seed, step])
    budget = cfg.max_minutes * 60.0
    log = (out / "log.jsonl").open("a")
    t_start = time.time() - elapsed
    bar = tqdm(total=cfg.max_steps, initial=step, disable=not progress, unit="step")

    def save():
        torch.save({"net": net.state_dict(), "opt": opt.state_dict(), "step": step,
                    "elapsed_s": time.time() - t_start, "config": asdict(cfg)}, ckpt)

    net.train()
    while step < cfg.max_steps and (time.time() - t_start) < budget:
        frac = min(1.0, (time.time() - t_start) / budget)
        for pg in opt.param_groups:
            pg["lr"] = cfg.lr * (0.02 + 0.98 * 0.5 * (1 + math.cos(math.pi * frac)))
        idx = rng.integers(0, n_train, cfg.batch_size)
        ramp = 1.0 if cfg.depth_noise_ramp <= 0 else min(1.0, 0.2 + 0.8 * frac / cfg.depth_noise_ramp)
        prior, obs, t, r = _batch(train_data, idx, g, cfg.depth_noise_m * ramp)
        pt, pr = net(prior, obs)
        loss = F.smooth_l1_loss(pt, t, beta=0.05) + F.smooth_l1_loss(pr, r, beta=0.05)
        opt.zero_grad()
        loss.backward()
        opt.step()
        step += 1
        bar.update(1)
        if step % cfg.log_every == 0:
            rec = {"step": step, "loss": loss.item(), "elapsed_s": time.time() - t_start}
            if step % (4 * cfg.log_every) == 0:
                rec.update(_val_errors(net, val_data))
            log.write(json.dumps(rec) + "\n")
            log.flush()
            bar.set_postfix(loss=f"{rec['loss']:.4f}")
        if step % cfg.checkpoint_every == 0:
            save()
    save()
    bar.close()
    summary = {"steps": step, "train_seconds": round(time.time() - t_start, 1), "train_pairs": n_train,
               "val_pairs": len(val_data["dt"]), "parameters": count_parameters(net), **_val_errors(net, val_data)}
    log.write(json.dumps({"final": summary}) + "\n")
    log.close()
    if export_dir is not None:
        import sys

        export(net, cfg, summary, export_dir, {"command": " ".join(["tightfit"] + sys.argv[1:])})
    return summary


def export(net: TrackNet, cfg: TrainConfig, summary: dict, export_dir: str | pathlib.Path,
           extra: dict | None = None) -> pathlib.Path:
    """Write weights (float32 state dict) and a manifest saying how they were made."""
    d = pathlib.Path(export_dir)
    d.mkdir(parents=True, exist_ok=True)
    path = d / "tracknet.pt"
    # float16 on disk halves the file (about 3 MB); loading converts back to float32.
    half = {k: (v.half() if v.is_floating_point() else v) for k, v in net.state_dict().items()}
    torch.save({"net": half, "width": net.width, "crop_px": net.crop_px, "inputs": net.inputs,
                "depth_scale_m": net.depth_scale_m, "dtype": "float16"}, path)
    objects = json.loads((pathlib.Path(cfg.data_dir) / "objects.json").read_text())
    manifest = {"weights": path.name, "train_config": asdict(cfg), "training": summary,
                "data": {"dir": cfg.data_dir, "objects": objects["objects"], "generator_seed": objects["seed"],
                         "generator_config": objects["config"],
                         "pairs": summary.get("train_pairs", 0) + summary.get("val_pairs", 0)},
                **(extra or {})}
    (d / "manifest.json").write_text(json.dumps(manifest, indent=2))
    return path


def load_network(path: str | pathlib.Path) -> TrackNet:
    state = torch.load(path, weights_only=False, map_location="cpu")
    net = TrackNet(width=state["width"], crop_px=state["crop_px"], inputs=state.get("inputs", "rgbd"),
                   depth_scale_m=state.get("depth_scale_m", DEPTH_SCALE_M))
    net.load_state_dict({k: (v.float() if v.is_floating_point() else v) for k, v in state["net"].items()})
    return net.eval()


def evaluate_pairs(weights: str | pathlib.Path, data_dir: str | pathlib.Path, models, iterations: int = 2,
                   limit: int = 1000) -> dict:
    """Translation/rotation errors on held-out synthetic pairs after 1..iterations steps.

    Steps after the first re-render the prior at the new pose in the same crop window (as the
    tracker does), against the same observed crop.
    """
    from tightfit.perception.render import CropWindow, PriorRenderer
    from tightfit.perception.se3 import apply_delta, delta_between
    from tightfit.perception.synthetic import _rel
    from tightfit.robot.interfaces import CameraIntrinsics

    torch.set_num_threads(1)
    net = load_network(weights)
    data = _load(load_shards(data_dir))
    names = json.loads((pathlib.Path(data_dir) / "objects.json").read_text())["objects"]
    by_name = {m.name: m for m in models}
    renderer = PriorRenderer([by_name[n] for n in names])
    n = min(limit, len(data["dt"]))
    errs = {k: ([], []) for k in range(iterations + 1)}
    t_net = 0.0
    for i in range(n):
        T_prior = data["T_prior"][i].astype(float)
        c = data["centre"][i].astype(float)
        T_true = apply_delta(T_prior, data["dt"][i], data["dw"][i], c)
        fx, fy, cx, cy, w, h = data["K"][i]
        K = CameraIntrinsics(int(w), int(h), float(fx), float(fy), float(cx), float(cy))
        win = CropWindow(*map(float, data["win"][i]))
        z0 = float(data["z0"][i])
        obs = to_input(data["obs_rgb"][i:i + 1], data["obs_depth"][i:i + 1])
        T = T_prior
        for k in range(iterations + 1):
            dt, dw = delta_between(T, T_true, c)
            errs[k][0].append(np.linalg.norm(dt) * 1e3)
            errs[k][1].append(np.degrees(np.linalg.norm(dw)))
            if k == iterations:
                break
            if k == 0:
                prior = to_input(data["prior_rgb"][i:i + 1], data["prior_depth"][i:i + 1])
            else:
                p_rgb, p_d, _ = renderer.render(names[int(data["obj"][i])], T, K, win)
                prior = to_input(p_rgb[None], _rel(p_d, z0)[None])
            t0 = time.perf_counter()
            with torch.inference_mode():
                pt, pr = net(prior, obs)
            t_net += time.perf_counter() - t0
            T = apply_delta(T, pt[0].numpy() * MAX_TRANS_M, pr[0].numpy() * MAX_ROT_RAD, c)
    out = {"pairs": n}
    for k, (et, er) in errs.items():
        out[f"after_{k}_steps"] = {"trans_median_mm": float(np.median(et)), "trans_mean_mm": float(np.mean(et)),
                                   "rot_median_deg": float(np.median(er)), "rot_mean_deg": float(np.mean(er))}
    out["network_ms_batch1"] = t_net / max(1, n * iterations) * 1e3
    renderer.close()
    return out
