"""Run every benchmark, one subprocess each, and collect their tables.

Writes each script's table to ``<out>/<name>.md``, all of them (with the
date, host, git commit and the command lines) to ``<out>/ALL.md``, and the
throughput plot (``plot_throughput.py`` over bench_rollout and gpu_evaluate)
to ``<out>/throughput.png``. A script that fails, times out or lacks a
dependency gets its error in its section; the others still run.
``gpu_evaluate`` runs only when JAX sees an accelerator (checked in a
subprocess, so this process never holds the GPU).

    python benchmarks/run_all.py --smoke --out results/smoke
    python benchmarks/run_all.py --gpu --out results/gpu [--only bench_rollout,bench_gradient]
"""

from __future__ import annotations

import argparse
import datetime
import importlib.util
import os
import platform
import subprocess
import sys
import time

HERE = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.dirname(HERE)

# name -> (arguments for the full CPU run, arguments for --gpu, modules it needs)
SCRIPTS = {
    "bench_evaluate": ([], ["--batch", "16384"], []),
    "bench_peers": ([], [], ["ruckig", "roboticstoolbox"]),
    "bench_realtime": ([], [], []),
    "precision": ([], [], []),
    "gpu_evaluate": ([], [], []),
    "bench_rollout": (
        ["--batches", "64,256"],
        ["--batches", "256,1024,4096,16384", "--cpu-max-batch", "4096"],
        ["mujoco"],
    ),
    "bench_gradient": (
        ["--batch", "16", "--horizons", "200,1000"],
        ["--batch", "4096", "--horizons", "200,1000,2000", "--no-remat", "200"],
        ["mujoco"],
    ),
    "bench_compile": ([], ["--no-differentiable-forward"], ["mujoco"]),
}
THROUGHPUT = ("bench_rollout", "gpu_evaluate")


def accelerator() -> str:
    """JAX's default backend, asked in a subprocess ('cpu', 'gpu', ... or 'unknown')."""
    result = subprocess.run(
        [sys.executable, "-c", "import jax; print(jax.default_backend())"],
        capture_output=True,
        text=True,
        check=False,
        cwd=ROOT,
    )
    return result.stdout.strip().splitlines()[-1] if result.returncode == 0 else "unknown"


def clean(text: str) -> str:
    """Drop import chatter (MJX's optional warp backend) from a script's output."""
    return "\n".join(line for line in text.splitlines() if not line.startswith("Failed to import"))


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--smoke", action="store_true", help="every script with --smoke")
    parser.add_argument("--gpu", action="store_true", help="GPU sizes")
    parser.add_argument("--only", default=None, help="comma-separated script names")
    parser.add_argument("--out", default=os.path.join(ROOT, "results", "benchmarks"))
    parser.add_argument("--timeout", type=float, default=None, help="seconds per script")
    parser.add_argument(
        "--extra", action="append", default=[], help="NAME=ARGS: more arguments for one script"
    )
    args = parser.parse_args(argv)
    names = list(SCRIPTS)
    if args.only:
        names = [n.strip() for n in args.only.split(",")]
        unknown = sorted(set(names) - set(SCRIPTS))
        if unknown:
            parser.error(f"unknown scripts {unknown}; the scripts are {list(SCRIPTS)}")
    extra = {}
    for item in args.extra:
        name, _, rest = item.partition("=")
        extra[name] = rest.split()
    os.makedirs(args.out, exist_ok=True)
    backend = accelerator()
    commit = subprocess.run(
        ["git", "rev-parse", "--short", "HEAD"],
        capture_output=True,
        text=True,
        cwd=ROOT,
        check=False,
    ).stdout.strip()
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join(p for p in (ROOT, env.get("PYTHONPATH")) if p)
    sections = []
    start_all = time.perf_counter()
    for name in names:
        full, gpu, needs = SCRIPTS[name]
        command = [sys.executable, os.path.join("benchmarks", f"{name}.py")]
        if args.smoke:
            command.append("--smoke")
        else:
            command += gpu if args.gpu else full
        command += extra.get(name, [])
        shown = " ".join(["python", *command[1:]])
        missing = [m for m in needs if importlib.util.find_spec(m) is None]
        if name == "gpu_evaluate" and backend in ("cpu", "unknown") and not args.only:
            text = f"skipped: no accelerator (JAX backend {backend})"
        elif missing:
            text = f"skipped: {', '.join(missing)} not installed"
        else:
            print(f"[run_all] {shown}", file=sys.stderr, flush=True)
            start = time.perf_counter()
            try:
                result = subprocess.run(
                    command,
                    capture_output=True,
                    text=True,
                    cwd=ROOT,
                    env=env,
                    timeout=args.timeout,
                    check=False,
                )
                text = clean(result.stdout).strip()
                if result.returncode != 0:
                    tail = "\n".join(result.stderr.strip().splitlines()[-15:])
                    text += f"\n\nFAILED (exit {result.returncode}):\n```\n{tail}\n```"
            except subprocess.TimeoutExpired as error:
                partial = error.stdout.decode() if isinstance(error.stdout, bytes) else ""
                text = clean(partial).strip() + f"\n\nTIMED OUT after {args.timeout} s"
            text += f"\n\n({time.perf_counter() - start:.0f} s wall)"
            print(f"[run_all] {name}: {time.perf_counter() - start:.0f} s", file=sys.stderr)
        with open(os.path.join(args.out, f"{name}.md"), "w") as f:
            f.write(text + "\n")
        sections.append(f"## {name}\n\n`{shown}`\n\n{text}\n")
    plot_files = [
        os.path.join(args.out, f"{n}.md")
        for n in THROUGHPUT
        if n in names and os.path.exists(os.path.join(args.out, f"{n}.md"))
    ]
    plot_note = ""
    if plot_files:
        png = os.path.join(args.out, "throughput.png")
        result = subprocess.run(
            [sys.executable, os.path.join(HERE, "plot_throughput.py"), *plot_files, "--out", png],
            capture_output=True,
            text=True,
            cwd=ROOT,
            check=False,
        )
        plot_note = (
            f"Plot: `{os.path.relpath(png, args.out)}`"
            if result.returncode == 0
            else f"Plot failed: {result.stderr.strip().splitlines()[-1:]}"
        )
    mode = "smoke" if args.smoke else ("gpu" if args.gpu else "full (CPU sizes)")
    header = (
        f"# Benchmarks, {mode} sizes\n\n{datetime.datetime.now().isoformat(timespec='seconds')}, "
        f"{platform.node()} ({platform.machine()}, {os.cpu_count()} cores), JAX backend {backend}, "
        f"commit {commit or '?'}; {time.perf_counter() - start_all:.0f} s in all. {plot_note}\n"
    )
    with open(os.path.join(args.out, "ALL.md"), "w") as f:
        f.write(header + "\n" + "\n".join(sections))
    print(header + "\n" + "\n".join(sections))


if __name__ == "__main__":
    main()
