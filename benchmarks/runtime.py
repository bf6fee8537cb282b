"""Run-time latency, one thread: ``python benchmarks/runtime.py [--checkpoint PATH] [--steps N]
[--recording PARQUET ...] [--context] [--json OUT] [--markdown docs/benchmarks.md
[--markdown-block NAME]]``.

A checkpoint (default ``runs/quick/best.pt``, the README's main command) replays the shipped
sample recording (``data/sample``, forward walking, cycled) through ``pinkp.runtime.Stream``
with the Clarabel refinement on the 4 refinement links (lower legs and forearms, angular
velocities and orientations from the IMUs) and the paper's 31 joints. Each ``--recording``
(a dataset parquet file: e.g. an imported real recording, ``python -m pinkp.mocap``) is
replayed the same way and its ``Stream.step`` timed beside the sample's: real motion is where
every step solves a program. After ``--warmup`` steps, ``--steps``
steps are timed (``time.perf_counter``): the whole ``Stream.step``, frame after frame as an
application calls it; then, each in its own loop over the windows and refinement problems
those steps met (the same warm-up first), the network's forward pass (the packed Rust network,
with its weights in each of ``pinkp.runtime.network.PRECISIONS``) and the refinement alone
(the Rust refiner on the step's prediction and measurement); p50/p99 in microseconds. Each
loop runs one thing at a time, so no other network's weights pass through the caches between
two calls.

Peers, same process, same refinement problems (the first ``--peer-steps`` of the timed steps,
after the same warm-up count): the same cone program assembled per step from the public
kinematics API with numpy/scipy and solved by clarabel-python, and as a nonlinear program
built per step for CasADi + IPOPT (the paper's refiner; it has no orientation terms, so it
solves the paper's program, the angular velocities alone, and is compared with pinkp's
refinement of that program) — ``pinkp.runtime.peers``. ``agree`` is the largest difference
between pinkp's refined state and either peer's over those problems;
``refine_iterations`` counts Clarabel's interior-point iterations per timed refinement; a step whose
prediction already holds every cone within the joint limits takes none (no program is solved),
so the peers, which solve every step, are compared with the steps that solve one.
Single thread: ``RAYON_NUM_THREADS=1`` is set before pinkp loads and ``torch.set_num_threads(1)``.

``--context``: the stream's refinement solves the context joints too
(``Stream.from_checkpoint(context=True)``); the peers then solve the whole model's program from
the context joints' prior, and their predicted joints are compared.
"""

from __future__ import annotations

import os

os.environ.setdefault("RAYON_NUM_THREADS", "1")  # before pinkp starts its thread pool

import argparse
import sys
import time
from pathlib import Path

import numpy as np
import torch

from pinkp.checkpoint import checkpoint_folders
from pinkp.config import Config
from pinkp.dataset.windows import NETWORK_INPUTS
from pinkp.kinematics import context_prior, refinement_model
from pinkp.markdown import publish
from pinkp.resources import default_urdf, sample_dataset
from pinkp.runtime import Stream
from pinkp.runtime.network import DEFAULT_PRECISION, PRECISIONS, pack
from pinkp.runtime.peers import (
    linearize,
    rotation_terms,
    solve_casadi_ipopt,
    solve_clarabel_python,
)
from pinkp.runtime.refine import DEFAULT_ROTATION_EPSILON, Refiner
from pinkp.runtime.replay import read_replay
from pinkp.runtime.stream import DEFAULT_EPSILON

ROOT = Path(__file__).resolve().parents[1]
SAMPLE = "S02_forward_walking_normal.parquet"


def percentiles(seconds: list[float]) -> dict[str, float]:
    us = np.asarray(seconds) * 1e6
    return {"p50": float(np.percentile(us, 50)), "p99": float(np.percentile(us, 99))}


def timed(f, *args):
    start = time.perf_counter()
    out = f(*args)
    return out, time.perf_counter() - start


def machine_jitter(steps: int, warmup: int) -> dict[str, float]:
    """p50/p99 (µs) of a fixed arithmetic workload of about a step's length (the same float32
    matrix-vector products every time, 4 MB of matrix): what this machine's scheduling and
    caches alone spread a constant amount of work over, next to which the p99s above read."""
    rng = np.random.default_rng(0)
    matrix = rng.normal(size=(1024, 1024)).astype(np.float32)
    vector = rng.normal(size=1024).astype(np.float32)

    def work():
        for _ in range(8):
            matrix @ vector

    return percentiles([timed(work)[1] for _ in range(warmup + steps)][warmup:])


def precision_accuracy(
    stream: Stream, nets: dict[str, object], state_folders: list[Path], stride: int
) -> dict:
    """How far the packed networks (``nets``, by precision) are from torch on the test windows,
    per weight precision: max |Δs| and |Δṡ| over all steps, and the change of pMAE at t = 30
    (deg, all joints)."""
    from pinkp.dataset.windows import WindowDataset

    ds = WindowDataset(state_folders, "test", stream.joint_names, stream.imu_links, stride=stride)
    w = ds[torch.arange(len(ds))]
    with torch.no_grad():
        # The packed network runs in the closed loop (for a network told its buffer's source).
        inputs = (w[k] for k in NETWORK_INPUTS)
        ts, tv = stream._net(*inputs, loop=True)
    truth = w["s"][:, 29].numpy()
    torch_pmae = float(np.degrees(np.abs(ts[:, 29].numpy() - truth).mean()))
    out = {}
    for precision, packed in nets.items():
        ds_max = dv_max = 0.0
        s30 = []
        for i in range(len(ds)):
            x = [w[k][i].double().numpy().ravel() for k in NETWORK_INPUTS]
            s, sdot, _ = packed.forward(*x)
            s, sdot = s.reshape(ts.shape[1:]), sdot.reshape(ts.shape[1:])
            ds_max = max(ds_max, float(np.abs(s - ts[i].numpy()).max()))
            dv_max = max(dv_max, float(np.abs(sdot - tv[i].numpy()).max()))
            s30.append(s[29])
        pmae = float(np.degrees(np.abs(np.array(s30) - truth).mean()))
        out[precision] = {"max_ds": ds_max, "max_dsdot": dv_max, "dpMAE30_deg": pmae - torch_pmae}
    out["windows"] = len(ds)
    return out


def replay_steps(stream: Stream, path: Path, steps: int, warmup: int) -> tuple[list, list, list]:
    """``Stream.step`` latencies (s) over ``path`` cycled, after ``warmup`` steps, and every
    step's network window and refinement problem."""
    core = stream._core  # the step's window comes from the stream's own state
    frames = read_replay(path, stream.imu_links, stream.joint_names)
    count = len(frames["t"])
    stream.reset(frames["s"][0], frames["sdot"][0])
    step_s, windows, problems = [], [], []
    for k in range(warmup + steps):
        i = k % count
        if i == 0 and k:  # a new lap starts from the recording's state, as a new take would
            stream.reset(frames["s"][0], frames["sdot"][0])
        acc, ori, gyro = frames["acc"][i], frames["ori"][i], frames["gyro"][i]
        pred = stream.step(acc, ori, gyro)
        if k >= warmup:
            step_s.append(pred.latency_s)
        windows.append(tuple(np.copy(a) for a in core.window()))
        m = stream._measure(ori, gyro)
        x = (m.base_pose, m.base_twist, pred.s[0], pred.sdot[0], m.link_velocity, m.mask)
        rotation = m.rotation_arrays()
        problems.append(
            (*(np.copy(a) for a in x), rotation["link_rotation"], rotation["rotation_mask"])
        )
    return step_s, windows, problems


def run(
    checkpoint: Path,
    steps: int,
    warmup: int,
    peer_steps: int,
    recordings: list[Path],
    context: bool = False,
) -> dict:
    torch.set_num_threads(1)
    stream = Stream.from_checkpoint(checkpoint, context=context)
    state = torch.load(checkpoint, weights_only=True, map_location="cpu")
    config = Config.from_dict(state["config"])
    nets = {precision: pack(stream._net, precision) for precision in PRECISIONS}
    accuracy = precision_accuracy(stream, nets, checkpoint_folders(state), config.data.eval_stride)
    prior = context_prior(stream.model, stream.joint_names, stream._net.held_joints)
    n, dofs = len(stream.joint_names), stream.model.dofs
    refiner = Refiner(stream.model, stream.refine_links, DEFAULT_EPSILON, context_prior=prior)
    paper = Refiner(stream.model, stream.refine_links, DEFAULT_EPSILON, context_prior=prior)
    step_s, windows, problems = replay_steps(stream, sample_dataset() / SAMPLE, steps, warmup)
    real = {}
    for path in recordings:
        latencies, _, recorded = replay_steps(stream, path, steps, warmup)
        solved = 0
        for x in recorded[warmup:]:
            refiner.refine(*x[:6], link_rotation=x[6], rotation_mask=x[7])
            solved += refiner.iterations > 0
        real[path.stem] = {**percentiles(latencies), "solved_steps": solved}

    def loop(f, inputs) -> list[float]:
        return [timed(f, *args)[1] for args in inputs][warmup:]

    net_s = {precision: loop(net.forward, windows) for precision, net in nets.items()}
    refine_s, iterations = [], []
    for k, x in enumerate(problems):
        _, t = timed(lambda x=x: refiner.refine(*x[:6], link_rotation=x[6], rotation_mask=x[7]))
        if k >= warmup:
            refine_s.append(t)
            iterations.append(refiner.iterations)
    held_s = []
    if dofs > n:  # the same problems with the context joints held, in the same process
        held_model = refinement_model(default_urdf(), stream.joint_names, stream._net.held_joints)
        held = Refiner(held_model, stream.refine_links, DEFAULT_EPSILON)
        for k, x in enumerate(problems):
            _, t = timed(lambda x=x: held.refine(*x[:6], link_rotation=x[6], rotation_mask=x[7]))
            if k >= warmup:
                held_s.append(t)
    problems = problems[warmup : 2 * warmup + peer_steps]  # the peers' own warm-up first
    peers: dict[str, list[float]] = {"clarabel_python_us": [], "casadi_ipopt_us": []}
    agree = {"clarabel_python_us": 0.0, "casadi_ipopt_us": 0.0}
    links, eps = stream.refine_links, [DEFAULT_EPSILON] * len(stream.refine_links)
    rotation_eps = [DEFAULT_ROTATION_EPSILON] * len(links)
    for j, (bp, bt, s, sdot, measured, mask, rotation, _) in enumerate(problems):
        with_rotation = refiner.refine(
            bp, bt, s, sdot, measured, mask, link_rotation=rotation,
            rotation_mask=np.ones(len(links)),
        )  # fmt: skip
        without = paper.refine(bp, bt, s, sdot, measured, mask)
        ours = {
            "clarabel_python_us": np.concatenate(with_rotation[:2]) - np.r_[s, sdot],
            "casadi_ipopt_us": np.concatenate(without[:2]) - np.r_[s, sdot],
        }
        rotation = rotation.reshape(-1, 3, 3)
        # The peers solve every degree of freedom, the context joints from their prior.
        s_all, sdot_all = np.r_[s, prior], np.r_[sdot, np.zeros(dofs - n)]
        for name in peers:
            start = time.perf_counter()
            lin = linearize(stream.model, links, bp, bt, s_all, sdot_all)
            if name == "clarabel_python_us":
                terms = rotation_terms(stream.model, links, bp, s_all, rotation)
                x, _ = solve_clarabel_python(
                    lin, eps, measured, mask, rotation=terms, rotation_epsilon=rotation_eps
                )
            else:
                x, _ = solve_casadi_ipopt(lin, eps, measured, mask)
            elapsed = time.perf_counter() - start
            x = np.r_[x[:n], x[dofs : dofs + n]]  # the predicted joints' steps
            if j >= warmup:
                peers[name].append(elapsed)
                agree[name] = max(agree[name], float(np.abs(x - ours[name]).max()))
    return {
        "step_us": percentiles(step_s),
        "net_us": percentiles(net_s[DEFAULT_PRECISION]),
        "net_us_by_precision": {p: percentiles(t) for p, t in net_s.items()},
        "refine_us": percentiles(refine_s),
        **({"refine_held_us": percentiles(held_s)} if held_s else {}),
        # A step whose prediction holds every cone within its limits solves no program
        # (crates/pinkp_kin/src/refine.rs: no Clarabel iteration); the peers solve every
        # step, so they compare with the steps that do.
        "refine_solved_us": percentiles(
            [t for t, n in zip(refine_s, iterations, strict=True) if n > 0]
        ),
        "refine_solved_steps": sum(n > 0 for n in iterations),
        "refine_iterations": {
            "mean": float(np.mean(iterations)),
            "p50": float(np.median(iterations)),
            "max": int(np.max(iterations)),
        },
        "peers": {k: percentiles(v) for k, v in peers.items()},
        "agree": agree,
        "recordings": real,
        "machine_jitter_us": machine_jitter(steps, warmup),
        "precision": {"used": DEFAULT_PRECISION, **accuracy},
        "steps": steps,
        "peer_steps": len(peers["casadi_ipopt_us"]),
        "threads": {"rayon": os.environ["RAYON_NUM_THREADS"], "torch": torch.get_num_threads()},
        "context_joints": dofs - n,
    }


def _precision_label(precision: str, r: dict) -> str:
    return f"{precision} — the stream's" if precision == r["precision"]["used"] else precision


def markdown(r: dict) -> str:
    every, ours = r["refine_us"], r["refine_solved_us"]
    rows = [
        "| one thread | p50 (µs) | p99 (µs) | p50 ratio to pinkp's solved refinements |",
        "|---|---|---|---|",
        f"| `Stream.step` (network + refinement + buffer), synthetic sample | "
        f"{r['step_us']['p50']:.0f} | {r['step_us']['p99']:.0f} | |",
        *(
            f"| `Stream.step`, recording `{name}` ({x['solved_steps']} of {r['steps']} steps "
            f"solve a program) | {x['p50']:.0f} | {x['p99']:.0f} | |"
            for name, x in r.get("recordings", {}).items()
        ),
        *(
            f"| network forward (packed, Rust, {_precision_label(p, r)}) | {t['p50']:.0f} | "
            f"{t['p99']:.0f} | |"
            for p, t in r["net_us_by_precision"].items()
        ),
        f"| refinement, pinkp (Rust + Clarabel), every step | {every['p50']:.0f} | "
        f"{every['p99']:.0f} | |",
        f"| refinement, pinkp, the {r['refine_solved_steps']} steps that solve a program | "
        f"{ours['p50']:.0f} | {ours['p99']:.0f} | 1 |",
    ]
    if "refine_held_us" in r:
        held = r["refine_held_us"]
        rows.append(
            f"| refinement, pinkp, the same steps with the context joints held | "
            f"{held['p50']:.0f} | {held['p99']:.0f} | {held['p50'] / ours['p50']:.2f}x |"
        )
    jitter = r["machine_jitter_us"]
    for key, label in (
        ("clarabel_python_us", "refinement, numpy/scipy + clarabel-python, built per step"),
        (
            "casadi_ipopt_us",
            "refinement, CasADi + IPOPT, built per step (the paper's program: no orientations)",
        ),
    ):
        p = r["peers"][key]
        rows.append(
            f"| {label} | {p['p50']:.0f} | {p['p99']:.0f} | {p['p50'] / ours['p50']:.0f}x |"
        )
    rows.append(
        f"| fixed workload (8 float32 matrix-vector products, 4 MB): the machine's own spread | "
        f"{jitter['p50']:.0f} | {jitter['p99']:.0f} | |"
    )
    acc = r["precision"]
    errors = "; ".join(
        f"{p}: max |Δs| {acc[p]['max_ds']:.1e} rad, |Δṡ| {acc[p]['max_dsdot']:.1e} rad/s, "
        f"pMAE@30 {acc[p]['dpMAE30_deg']:+.4f} deg"
        for p in PRECISIONS
    )
    rows.append(
        f"\nPacked weights against torch on the {acc['windows']} test windows: {errors}; the "
        f"stream uses {acc['used']}."
    )
    rows.append(
        f"{r['steps']} timed steps ({r['peer_steps']} for the peers) after warm-up; solutions "
        f"agree to {r['agree']['clarabel_python_us']:.1e} (clarabel-python, with orientations) "
        f"and {r['agree']['casadi_ipopt_us']:.1e} (IPOPT, without); pinkp's Clarabel takes "
        f"{r['refine_iterations']['mean']:.1f} "
        f"interior-point iterations per step (at most {r['refine_iterations']['max']}); the other "
        f"{r['steps'] - r['refine_solved_steps']} steps' predictions already hold every cone "
        "within the joint limits, and the refinement keeps them without a solve. Written by "
        "`benchmarks/runtime.py --markdown docs/benchmarks.md`."
    )
    if r.get("context_joints"):
        rows.append(
            f"The refinement solves {r['context_joints']} context joints beside the network's "
            "(`--context`)."
        )
    return "\n".join(rows)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--checkpoint", type=Path, default=ROOT / "runs" / "quick" / "best.pt")
    parser.add_argument("--steps", type=int, default=1000)
    parser.add_argument("--warmup", type=int, default=100)
    parser.add_argument("--peer-steps", type=int, default=200)
    parser.add_argument(
        "--recording",
        type=Path,
        nargs="*",
        default=[],
        metavar="PARQUET",
        help="recordings (dataset parquet files) whose Stream.step is timed beside the sample's",
    )
    parser.add_argument("--context", action="store_true", help="solve the context joints too")
    parser.add_argument("--json", type=Path)
    parser.add_argument("--markdown", type=Path)
    parser.add_argument("--markdown-block", default="runtime", metavar="NAME")
    args = parser.parse_args(argv)
    missing = [p for p in args.recording if not p.is_file()]
    if missing:
        print(f"no recording {missing[0]}", file=sys.stderr)
        return 2
    if not args.checkpoint.is_file():
        print(f"no checkpoint {args.checkpoint}: run bash scripts/main.sh first", file=sys.stderr)
        return 2
    result = run(
        args.checkpoint, args.steps, args.warmup, args.peer_steps, args.recording, args.context
    )
    publish(markdown(result), result, args.markdown_block, args.json, args.markdown)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
