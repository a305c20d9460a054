"""CPU benchmark of the litho core: tiled inference, checkpointed gradients, training wall time.

Run from the project root::

    .venv/bin/python benchmarks/bench_litho.py

Each case runs in its own subprocess so that its peak resident memory (``ru_maxrss``) is its own;
results go to ``benchmarks/results/litho_cpu.json`` with the command that produced them.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
RESULTS = ROOT / "benchmarks" / "results" / "litho_cpu.json"
PAIRS = ROOT.parent / "shared" / "data" / "litho_pairs" / "registered"
TABLE_S1 = {"name": "neural", "f0": 100, "fi": 100, "n_blocks": 2, "r": 8}
BASE_SIDE = 128  # input pixels of the 1× layout (1 µm grid → 1024² outputs at r = 8)
TILE = 128


def _peak_mib() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024  # Linux reports KiB


def case_idle() -> dict:
    """Resident memory of a process that has only imported torch and labflow.litho."""
    import torch  # noqa: F401

    import labflow.litho.base  # noqa: F401
    import labflow.optics.tiling  # noqa: F401

    return {}


def case_infer(growth: int, tiled: bool) -> dict:
    """Table S1 model (r = 8) over a layout ``growth`` times the 1× area, HDF5 in and out."""
    import h5py
    import numpy as np
    import torch

    from labflow.litho.registry import build_model

    torch.manual_seed(0)
    model = build_model(**TABLE_S1).eval()
    side = BASE_SIDE * int(growth**0.5)
    s = model.scale
    with tempfile.TemporaryDirectory() as tmp, h5py.File(Path(tmp) / "bench.h5", "w") as f:
        rng = np.random.default_rng(0)
        layout = f.create_dataset("layout", (side, side), np.float32, chunks=(TILE, TILE))
        for y in range(0, side, TILE):
            layout[y : y + TILE] = rng.random((min(TILE, side - y), side), np.float32) * 1e-6
        out = f.create_dataset(
            "heights", (s * side, s * side), np.float32, chunks=(s * TILE // 2, s * TILE // 2)
        )
        start = time.perf_counter()
        if tiled:
            model.predict_array(layout, out, tile=TILE)
        else:
            with torch.no_grad():
                out[...] = model(torch.from_numpy(layout[...])[None, None])[0, 0].numpy()
        seconds = time.perf_counter() - start
    return {
        "layout_px": [side, side],
        "output_px": [s * side, s * side],
        "seconds": seconds,
        "output_megapixels_per_s": (s * side) ** 2 / 1e6 / seconds,
    }


def case_grad(mode: str, side: int) -> dict:
    """Forward + backward to a (side, side) layout: plain autograd, or tiled with/without checkpointing."""
    import torch

    from labflow.litho.registry import build_model

    torch.manual_seed(0)
    model = build_model(**TABLE_S1)
    layout = (torch.rand(1, 1, side, side) * 1e-6).requires_grad_()
    start = time.perf_counter()
    if mode == "plain":
        heights = model(layout)
    else:
        heights = model.forward_tiled(layout, tile=TILE // 2, use_checkpoint=mode == "tiled_checkpoint")
    (heights / 1e-6).square().mean().backward()
    seconds = time.perf_counter() - start
    return {
        "layout_px": list(layout.shape[-2:]),
        "seconds": seconds,
        "grad_finite": bool(layout.grad.isfinite().all()),
    }


def case_train(epochs: int) -> dict:
    """Reduced neural model on the 96 real pairs, a fixed number of epochs (no early stop)."""
    from labflow.io.litho_pairs import load_litho_pairs
    from labflow.litho.train import TrainConfig, train

    pairs = load_litho_pairs(PAIRS)
    config = TrainConfig(crop=64, batch=8, steps_per_epoch=40, max_epochs=epochs, patience=epochs, lr=2e-3)
    start = time.perf_counter()
    result = train(pairs, {"name": "neural", "f0": 16, "fi": 16, "n_blocks": 2, "r": 1}, config)
    seconds = time.perf_counter() - start
    return {
        "pairs": len(pairs),
        "model": result.model_config,
        "train_config": result.config,
        "seconds": seconds,
        "seconds_per_epoch": seconds / len(result.val_loss),
        "val_scans": result.val_scans,
        "val_rmse_nm": result.val_rmse_nm,
    }


CASES = {"idle": case_idle, "infer": case_infer, "grad": case_grad, "train": case_train}


def run_case(name: str, **kwargs: object) -> dict:
    """Run one case in a fresh interpreter; return its result plus its peak RSS."""
    command = [sys.executable, __file__, "--case", name, json.dumps(kwargs)]
    done = subprocess.run(command, capture_output=True, text=True, check=True, cwd=ROOT)
    return json.loads(done.stdout.strip().splitlines()[-1])


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument(
        "--case", nargs=2, metavar=("NAME", "JSON_KWARGS"), help="internal: run one case here"
    )
    parser.add_argument("--train-epochs", type=int, default=5)
    args = parser.parse_args()
    if args.case:
        name, kwargs = args.case
        print(json.dumps(CASES[name](**json.loads(kwargs)) | {"peak_rss_mib": _peak_mib()}))
        return

    import torch

    started = time.perf_counter()
    idle = run_case("idle")["peak_rss_mib"]
    infer = {f"tiled_{g}x": run_case("infer", growth=g, tiled=True) for g in (1, 4, 16, 64)}
    infer |= {f"untiled_{g}x": run_case("infer", growth=g, tiled=False) for g in (1, 4, 16)}
    grad = {
        f"{mode}_{side}px": run_case("grad", mode=mode, side=side)
        for side in (BASE_SIDE, 2 * BASE_SIDE, 4 * BASE_SIDE)
        for mode in ("plain", "tiled_checkpoint", "tiled_no_checkpoint")
    }
    train = run_case("train", epochs=args.train_epochs)
    plain, ckpt = grad[f"plain_{4 * BASE_SIDE}px"], grad[f"tiled_checkpoint_{4 * BASE_SIDE}px"]
    results = {
        "command": " ".join(
            [os.path.relpath(sys.executable, ROOT), "benchmarks/bench_litho.py", *sys.argv[1:]]
        ),
        "machine": {
            "platform": platform.platform(),
            "cpu_count": os.cpu_count(),
            "torch": torch.__version__,
            "torch_threads": torch.get_num_threads(),
            "load_average_at_start": os.getloadavg(),
        },
        "model": TABLE_S1,
        "tile_input_px": TILE,
        "idle_rss_mib": idle,
        "inference": infer,
        "inference_peak_rss_above_idle_mib": {k: v["peak_rss_mib"] - idle for k, v in infer.items()},
        "gradient": grad,
        "gradient_peak_rss_above_idle_mib": {k: v["peak_rss_mib"] - idle for k, v in grad.items()},
        "checkpoint_vs_plain_at_largest": {
            "memory_ratio_above_idle": (ckpt["peak_rss_mib"] - idle) / (plain["peak_rss_mib"] - idle),
            "time_ratio": ckpt["seconds"] / plain["seconds"],
        },
        "training": train,
        "total_seconds": time.perf_counter() - started,
    }
    RESULTS.parent.mkdir(parents=True, exist_ok=True)
    RESULTS.write_text(json.dumps(results, indent=2) + "\n")
    print(
        json.dumps(
            {k: results[k] for k in ("inference_peak_rss_above_idle_mib", "checkpoint_vs_plain_at_largest")},
            indent=2,
        )
    )


if __name__ == "__main__":
    main()
