"""Decision latency of the planner as the batch grows: E environments x N candidates.

Prints, for each device (CPU and, where present, CUDA) and E in 1, 16, 50, 150, the median and
p90 milliseconds of one decision of CTP (1 step) and of the diffusion baseline (K Heun steps),
the cost per environment, and the ratio diffusion / CTP measured in the same run. Also prints c,
the critic + inverse-dynamics cost relative to one denoiser evaluation, and the latency ratio's
ceiling (2K - 1 + c) / (1 + c).

    python benchmarks/planner_latency.py RUN_DIR [--envs 1 16 50 150] [--candidates 50]

CPU threads: `--threads`, else $CTP_THREADS, else torch's own count; the JSON's machine names it.
"""

from __future__ import annotations

import argparse
import json
import os
from pathlib import Path

import numpy as np
import torch

from ctp.errors import CTPError
from ctp.eval.latency import component_costs, measure_latency
from ctp.models import load_run, read_run_config
from ctp.planning.planner import Planner
from ctp.provenance import provenance


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("run_dir", type=Path)
    parser.add_argument("--envs", type=int, nargs="+", default=[1, 16, 50, 150])
    parser.add_argument("--candidates", type=int, default=50)
    parser.add_argument("--diffusion-steps", type=int, default=20)
    parser.add_argument(
        "--diffusion-max-envs",
        type=int,
        default=16,
        help="skip the diffusion baseline above this many environments on the CPU (it is slow)",
    )
    parser.add_argument("--repeats", type=int, default=10)
    parser.add_argument("--out", type=Path, default=None, help="write the rows as JSON here")
    parser.add_argument("--threads", type=int, default=None, help="torch CPU threads")
    args = parser.parse_args()
    threads = os.environ.get("CTP_THREADS") if args.threads is None else args.threads
    if threads is not None:
        if not str(threads).isdigit() or int(threads) < 1:
            parser.error(f"threads {threads!r} is not a positive integer")
        torch.set_num_threads(int(threads))
    try:
        read_run_config(args.run_dir)
    except CTPError as error:
        parser.error(str(error))

    devices = ["cpu"] + (["cuda"] if torch.cuda.is_available() else [])
    rows = []
    for device in devices:
        models = load_run(args.run_dir, device=device)
        rng = np.random.default_rng(0)
        span = models.normalizers.states
        for E in args.envs:
            obs = span.unnormalize(rng.uniform(-0.8, 0.8, (E, models.obs_dim)).astype(np.float32))
            ctp = Planner(models, sampler="ctm", steps=1, candidates=args.candidates, device=device)
            row = {"device": device, "envs": E, "candidates": args.candidates}
            row["ctp"] = measure_latency(ctp, obs, repeats=args.repeats)
            costs = component_costs(ctp, E, repeats=args.repeats)
            row["c"] = costs["c"]
            K = args.diffusion_steps
            row["ratio_ceiling"] = (2 * K - 1 + costs["c"]) / (1 + costs["c"])
            if device == "cuda" or E <= args.diffusion_max_envs:
                dif = Planner(
                    models, sampler="diffusion", steps=K, candidates=args.candidates, device=device
                )
                row["diffusion"] = measure_latency(dif, obs, repeats=max(3, args.repeats // 3))
                row["ratio"] = row["diffusion"]["median_ms"] / row["ctp"]["median_ms"]
            rows.append(row)
            dif_text = (
                f"diffusion-{K} {row['diffusion']['median_ms']:9.1f} ms  ratio {row['ratio']:5.1f}x"
                if "diffusion" in row
                else "diffusion skipped"
            )
            print(
                f"{device:4s} E={E:4d} x N={args.candidates}: CTP-1 {row['ctp']['median_ms']:8.2f} ms"
                f" (p90 {row['ctp']['p90_ms']:.2f}, {row['ctp']['median_ms'] / E:.3f} ms/env)  "
                f"{dif_text}  c={row['c']:.3f} ceiling {row['ratio_ceiling']:.1f}x",
                flush=True,
            )
    report = {"run_dir": str(args.run_dir), "rows": rows, **provenance(devices[-1])}
    if args.out:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(json.dumps(report, indent=2))


if __name__ == "__main__":
    main()
