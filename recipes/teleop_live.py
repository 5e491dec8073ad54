"""A policy or controller over a live link: robot, relay and ground agent in three processes.

    python recipes/teleop_live.py --policy bsac_d6 --link c-6 --episodes 20
    python recipes/teleop_live.py --policy bsac_d6 --link r-6 --episodes 50 --compare --json runs/teleop_live.json
    python recipes/teleop_live.py --policy predictive --link c-6 --loss 0.2 --episodes 50
    python recipes/teleop_live.py --policy results/bsac_d6_policy.pt --link c-6 --trace-down trace.csv
    python recipes/teleop_live.py --policy bsac_d6 --link c-6 --time-scale 0.25     # four times faster than real time
    python recipes/teleop_live.py make-trace results/live_link/heavy_tail_trace.csv # the heavy-tailed trace
    python recipes/teleop_live.py report results/live_link                          # summary.md and live_link.png

The robot steps FreeFloating on a wall clock (T_m = 0.04 s per control step times
``--time-scale``) and applies the newest command that has arrived; the relay shapes each
direction (``--link c-d`` or ``r-d`` as the delay model names them, plus loss, blackouts,
reordering, duplicates, or a trace of one-way delays in ms); the agent builds the
augmented state from what arrived and sends a command at every tick. Episode ``i`` starts
from the initial state of episode ``i`` of ``recipes/evaluate.py --seed S`` (the same
initial states). Everything binds to 127.0.0.1 unless ``--host`` says otherwise. Every
datagram is authenticated under a key made for the run (``--key-file``: read it from a file),
and the robot applies zero torque once its newest command is ``--watchdog`` steps past due
(docs/live_link.md).

By default the link's random parts (jitter, loss) replay the draws of the in-process
evaluation of the same seed and episodes (``--no-paired``: the relay draws its own).
``--compare`` also runs that in-process evaluation and reports both. Printed, and written
by ``--json``: success, steps, per direction the packets sent, delivered, late, lost,
expired (in flight at an episode's end) and dropped as malformed, the measured one-way
delays (ms of simulated time, i.e. wall ms / time scale) and the delay in steps at which
each packet was used beside the configured ones, the agent's decision latency, and how
late the processes woke after their ticks.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import platform
import random
import signal
import sys
import time
from pathlib import Path

from torchrl_teleop.files import refuse_quick_into_tracked
from torchrl_teleop.files import atomic_write_json
from torchrl_teleop.link import LinkConfig, load_trace, run_live

from torchrl_teleop.files import git_commit  # noqa: E402


def parse_args(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--policy", default="bsac_d6",
                   help="a shipped policy name, a policy file, or predictive / jacobian / zero")
    p.add_argument("--link", default="c-6", help="c-<d> (constant round trip d) or r-<d> (random downlink)")
    p.add_argument("--episodes", type=int, default=20)
    p.add_argument("--seed", type=int, default=0, help="the episodes' seed, as recipes/evaluate.py's")
    p.add_argument("--max-steps", type=int, default=250)
    p.add_argument("--time-scale", type=float, default=1.0,
                   help="wall-clock seconds per simulated second (0.25: four times faster than real time)")
    p.add_argument("--loss", type=float, default=0.0, help="downlink packet loss probability")
    p.add_argument("--uplink-loss", type=float, default=0.0)
    p.add_argument("--blackout", help="DURATION,PERIOD in steps: downlink blackouts (as CommInterruption)")
    p.add_argument("--reorder", type=float, default=0.0, help="probability that a packet is held back one step more")
    p.add_argument("--duplicate", type=float, default=0.0, help="probability that a packet is delivered twice")
    p.add_argument("--trace-down", help="CSV of one-way downlink delays in ms (column delay_ms); replaces d_o")
    p.add_argument("--trace-stride", type=int, default=250,
                   help="episode i replays the trace from row i * stride (default 250)")
    p.add_argument("--host", default="127.0.0.1", help="the address the three processes bind to")
    p.add_argument("--key-file", help="the run's key (64 hex digits), read by each process; default: a fresh key "
                                      "per run (torchrl_teleop.link.keys)")
    p.add_argument("--watchdog", default="3",
                   help="the robot's command watchdog: zero torque once the held command is this many steps past "
                        "due (an integer >= 0), or 'off' (default 3)")
    p.add_argument("--no-paired", action="store_true", help="the relay draws its own jitter and loss")
    p.add_argument("--compare", action="store_true", help="also run the in-process evaluation on the same states")
    p.add_argument("--json", metavar="OUT", help="write the result to OUT (atomically)")
    p.add_argument("--quiet", action="store_true")
    return p.parse_args(argv)


def make_trace(out: str, n: int = 12500, seed: int = 0, base_ms: float = 80.0, scale_ms: float = 20.0,
               alpha: float = 1.8, cap_ms: float = 1000.0) -> list[float]:
    """A heavy-tailed one-way delay trace: ``base + scale * (Pareto(alpha) - 1)`` ms,
    i.i.d., capped at ``cap_ms``, ``n`` rows (column ``delay_ms``)."""
    rng = random.Random(seed)
    rows = [min(cap_ms, base_ms + scale_ms * ((1.0 - rng.random()) ** (-1.0 / alpha) - 1.0)) for _ in range(n)]
    text = (f"# heavy-tailed one-way delays: {base_ms} + {scale_ms} * (Pareto(alpha={alpha}) - 1) ms, capped at "
            f"{cap_ms} ms, i.i.d., random.Random({seed}), {n} rows\n"
            f"# generated by: python recipes/teleop_live.py make-trace {out} --n {n} --seed {seed}\n"
            "delay_ms\n" + "".join(f"{v:.3f}\n" for v in rows))
    tmp = Path(str(out) + ".tmp")
    tmp.write_text(text)
    os.replace(tmp, out)
    return rows


def build_link(args) -> LinkConfig:
    blackout = tuple(int(x) for x in args.blackout.split(",")) if args.blackout else None
    trace = load_trace(args.trace_down) if args.trace_down else None
    watchdog = getattr(args, "watchdog", "3")
    if watchdog != "off" and not (watchdog.isdigit() and int(watchdog) <= 10_000):
        raise ValueError(f"--watchdog={watchdog!r} must be an integer in [0, 10000] (control steps past due) or 'off'")
    link = LinkConfig.named(args.link, loss=args.loss, uplink_loss=args.uplink_loss, blackout=blackout,
                            trace_ms=trace, trace_stride=args.trace_stride if trace else 0,
                            time_scale=args.time_scale, seed=args.seed,
                            watchdog=None if watchdog == "off" else int(watchdog))
    for d in (link.downlink, link.uplink):
        d.reorder, d.duplicate = args.reorder, args.duplicate
    return link


def policy_env_kwargs(spec: str) -> dict:
    """The FreeFloating options a policy was trained with (obstacles, ...); none for a controller."""
    if spec in ("predictive", "jacobian", "zero"):
        return {}
    if spec.endswith(".pt") or Path(spec).is_file():
        from torchrl_teleop.policies import load_policy

        return dict(load_policy(spec)[1].get("env_kwargs") or {})
    from torchrl_teleop.policies import pretrained

    return dict(pretrained.load(spec).env_kwargs)


def _fmt(d: dict, keys=("p50", "p95", "max")) -> str:
    if not d or not d.get("n"):
        return "-"
    return ", ".join(f"{k} {d[k]:.1f}" for k in keys if k in d)


def report(res: dict) -> None:
    print(f"policy {res['policy']}, link {res['link']['name']}, time scale {res['link']['time_scale']}, "
          f"{res['episodes']} episodes, seed {res['seed']}")
    print(f"live: success rate {res['success_rate']:.2f} (+/- {res['success_rate_stderr']:.2f} s.e.), "
          f"steps {res['steps_mean']:.1f} +/- {res['steps_std']:.1f}")
    if "in_process" in res:
        ip = res["in_process"]
        print(f"in-process (same initial states): success rate {ip['success_rate']:.2f}, steps {ip['steps_mean']:.1f}"
              f" +/- {ip['steps_std']:.1f}; same outcome in {res['paired_agreement']['same_outcome']:.2f} of the episodes")
    kept = [e for e in res["per_episode"] if e.get("on_model_steps") is not None]
    if kept:
        whole = sum(e["on_model_steps"] == e["steps"] for e in kept)
        print(f"episodes on the model's ticks throughout (every packet used at the tick the transforms say): "
              f"{whole} of {len(kept)}")
    wd = res.get("watchdog") or {}
    if wd.get("command_limit_steps") is None:
        print("command watchdog: off")
    else:
        flagged = wd["episodes"]
        print(f"command watchdog (zero torque once the held command is older than {wd['command_limit_steps']} "
              f"steps): {wd['steps']} steps in {len(flagged)} episodes"
              + (f" -- WATCHDOG EVENTS in episodes {flagged}" if flagged else ""))
    for name in ("downlink", "uplink"):
        d = res[name]
        print(f"{name}: sent {d['sent']}, delivered {d['delivered']}, late {d['late']}, lost {d['lost']}, "
              f"expired {d['expired']}, dropped as bad {d['dropped_bad']}")
        print(f"  one-way delay ms {_fmt(d['measured_ms'])} (released at {_fmt(d['configured_release_ms'])}, "
              f"nominal {_fmt(d['configured_nominal_ms'])}); steps used {_fmt(d['measured_steps'])}, configured "
              f"{_fmt(d['configured_steps'])}; used at the model's tick: {d['on_model_tick']}")
    print(f"agent decision latency ms {_fmt(res['agent_latency_ms'], ('p50', 'p95', 'p99', 'max'))}; sent after "
          f"its tick ms {_fmt(res['agent_send_after_tick_ms'], ('p50', 'p95', 'p99', 'max'))} (budget "
          f"{res['ticks_budget_ms']:.0f}); robot woke after its tick ms "
          f"{_fmt(res['robot_wake_after_tick_ms'], ('p50', 'p95', 'p99', 'max'))}")


CONDITIONS = [("c-6", "c-6"), ("r-6", "r-6"), ("c-6_loss0.2", "c-6, downlink loss 0.2"),
              ("trace", "c-6 uplink, heavy-tailed downlink trace")]
POLICIES = [("bsac_d6", "BSAC c-6 policy (bsac_d6)"), ("predictive", "predictive controller")]


def _q(d, k):
    return f"{d[k]:.1f}" if d and d.get("n") and k in d else "-"


def write_report(folder: str) -> str:
    """``summary.md`` and ``live_link.png`` in ``folder`` from the ``<policy>_<condition>.json`` there."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from torchrl_teleop.files import atomic_write_bytes, figure_png

    folder = Path(folder)
    runs = {}
    for pol, _ in POLICIES:
        for cond, _ in CONDITIONS:
            f = folder / f"{pol}_{cond}.json"
            if f.exists():
                runs[(pol, cond)] = json.loads(f.read_text())
    lines = ["# Live link: results", "",
             "Generated by `python recipes/teleop_live.py report results/live_link` from the JSON files here.", "",
             "## Success (50 episodes, seed 0, time scale 1.0)", "",
             "| controller | link | live success | in-process success | live steps | in-process steps | same outcome "
             "| same steps | in-process x_t by |",
             "| --- | --- | ---: | ---: | ---: | ---: | ---: | ---: | --- |"]
    for (pol, cond), r in runs.items():
        ip = r["in_process"]
        lines.append(
            f"| {pol} | {dict(CONDITIONS)[cond]} | {r['success_rate']:.2f} +/- {r['success_rate_stderr']:.2f} | "
            f"{ip['success_rate']:.2f} | {r['steps_mean']:.1f} +/- {r['steps_std']:.1f} | "
            f"{ip['steps_mean']:.1f} +/- {ip['steps_std']:.1f} | {r['paired_agreement']['same_outcome']:.2f} | "
            f"{r['paired_agreement']['same_steps']:.2f} | {ip['augmented_by'].split(' (')[0]} |")
    lines += ["", "## One-way delays: measured beside configured", "",
              "Configured: the model's delay n of every packet sent, in steps, and n x T_m in ms (the relay "
              "releases at (n - 1/2) x T_m). Measured: arrival (kernel stamp) minus send time, in ms of simulated "
              "time, and the step delay at which the receiver used the packet (its tick minus the packet's step). "
              "The per-packet error is measured minus configured (n x T_m) for the same packet: -T_m/2 = -20 ms "
              "by design (the half-step release), more when a sender or the relay ran late. "
              "'on tick': share of the received packets used at exactly the model's tick.", "",
              "| controller | link | direction | configured steps p50 / p95 / max (all sent) | configured ms p50 / p95 "
              "(received) | measured ms p50 / p95 / p99 | per-packet measured - configured ms p50 / p95 / max | "
              "steps used p50 / p95 | on tick |",
              "| --- | --- | --- | ---: | ---: | ---: | ---: | ---: | ---: |"]
    for (pol, cond), r in runs.items():
        for name in ("downlink", "uplink"):
            d = r[name]
            cs, mm, ms = d["configured_steps"], d["measured_ms"], d["measured_steps"]
            cm = d.get("received_configured_nominal_ms") or d["configured_nominal_ms"]
            err = d.get("received_error_ms") or {}
            lines.append(
                f"| {pol} | {cond} | {name} | {_q(cs, 'p50')} / {_q(cs, 'p95')} / {_q(cs, 'max')} | "
                f"{_q(cm, 'p50')} / {_q(cm, 'p95')} | {_q(mm, 'p50')} / {_q(mm, 'p95')} / {_q(mm, 'p99')} | "
                f"{_q(err, 'p50')} / {_q(err, 'p95')} / {_q(err, 'max')} | {_q(ms, 'p50')} / {_q(ms, 'p95')} | "
                f"{d['on_model_tick']:.4f} |")
    lines += ["", "## Packets", "",
              "sent / delivered (newest, used) / late (arrived older than the held one: discarded) / lost (dropped "
              "by the link model) / expired (arrived after its episode ended) / dropped as malformed (relay + "
              "receiver).", "",
              "| controller | link | downlink | uplink |", "| --- | --- | --- | --- |"]
    for (pol, cond), r in runs.items():
        cells = []
        for name in ("downlink", "uplink"):
            d = r[name]
            bad = sum(sum(v.values()) for v in d["dropped_bad"].values())
            cells.append(f"{d['sent']} / {d['delivered']} / {d['late']} / {d['lost']} / {d['expired']} / {bad}")
        lines.append(f"| {pol} | {cond} | {cells[0]} | {cells[1]} |")
    lines += ["", "## Timing of the processes (ms of wall time)", "",
              "Agent latency: from its wake-up at the tick to the command leaving. Sent after tick: from the "
              "nominal tick to the command leaving (the budget is T/2 = 20 ms; later commands may miss the "
              "robot's tick, which then holds the previous command). Robot and relay: how late they woke / "
              "released after their due time.", "",
              "| controller | link | agent latency p50 / p95 / p99 | sent after tick p50 / p95 / p99 / max | "
              "commands past T/2 | robot woke late p50 / p99 | relay released late p50 / p99 |",
              "| --- | --- | ---: | ---: | ---: | ---: | ---: |"]
    for (pol, cond), r in runs.items():
        a, s_, w, rl = (r["agent_latency_ms"], r["agent_send_after_tick_ms"], r["robot_wake_after_tick_ms"],
                        r["relay_release_after_due_ms"])
        past = r.get("agent_past_budget")
        lines.append(f"| {pol} | {cond} | {_q(a, 'p50')} / {_q(a, 'p95')} / {_q(a, 'p99')} | {_q(s_, 'p50')} / "
                     f"{_q(s_, 'p95')} / {_q(s_, 'p99')} / {_q(s_, 'max')} | {'-' if past is None else f'{past:.4f}'} | "
                     f"{_q(w, 'p50')} / {_q(w, 'p99')} | {_q(rl, 'p50')} / {_q(rl, 'p99')} |")
    lines += ["", "Commits and commands: " + "; ".join(sorted({f"`{r['command']}` at {r['commit']}"
                                                              for r in runs.values()})), ""]
    text = "\n".join(lines)
    tmp = folder / "summary.md.tmp"
    tmp.write_text(text)
    os.replace(tmp, folder / "summary.md")

    fig, axes = plt.subplots(1, 3, figsize=(16, 4.6))
    ax = axes[0]
    labels, live, inproc = [], [], []
    for (pol, cond), r in runs.items():
        labels.append(f"{'BSAC' if pol == 'bsac_d6' else 'pred.'}\n{cond.replace('_loss0.2', '+loss')}")
        live.append(r["success_rate"])
        inproc.append(r["in_process"]["success_rate"])
    x = list(range(len(labels)))
    ax.bar([i - 0.2 for i in x], inproc, 0.4, label="in process")
    ax.bar([i + 0.2 for i in x], live, 0.4, label="live link (time scale 1.0)")
    for i, (a, b) in enumerate(zip(inproc, live)):
        ax.text(i - 0.2, a + 0.01, f"{a:.2f}", ha="center", fontsize=6)
        ax.text(i + 0.2, b + 0.01, f"{b:.2f}", ha="center", fontsize=6)
    ax.set_xticks(x, labels, fontsize=7)
    ax.set_ylim(0, 1.08)
    ax.set_ylabel("success rate (50 episodes, same initial states)")
    ax.legend(fontsize=8, loc="lower left")
    ax = axes[1]
    for i, ((pol, cond), r) in enumerate(runs.items()):
        for j, name in enumerate(("downlink", "uplink")):
            d = r[name]
            cm = d.get("received_configured_nominal_ms") or d["configured_nominal_ms"]
            for q, mk in (("p50", "o"), ("p95", "^")):
                if cm.get("n") and d["measured_ms"].get("n"):
                    ax.scatter(cm[q], d["measured_ms"][q], marker=mk,
                               color=f"C{j}", s=25, alpha=0.8,
                               label=f"{name} {q}" if i == 0 else None)
    lim = [0, max(400, ax.get_xlim()[1])]
    ax.plot(lim, lim, "k:", lw=1, label="measured = configured")
    ax.fill_between(lim, [v - 40 for v in lim], [v + 40 for v in lim], color="grey", alpha=0.15,
                    label="within one control step")
    ax.set_xlim(lim)
    ax.set_ylim(lim)
    ax.set_xlabel("configured one-way delay (ms, n x T_m)")
    ax.set_ylabel("measured one-way delay (ms)")
    ax.legend(fontsize=7)
    ax = axes[2]
    for (pol, cond), r in runs.items():
        d = r.get("agent_send_after_tick_cdf")
        if not d:
            continue
        ax.plot(d["ms"], d["cdf"], lw=1, label=f"{pol} {cond}")
    ax.axvline(20, color="k", ls=":", lw=1, label="T/2 budget")
    ax.set_xscale("log")
    ax.set_xlim(0.5, 200)
    ax.set_xlabel("agent: command sent after its tick (ms, wall)")
    ax.set_ylabel("fraction of decisions")
    ax.legend(fontsize=6)
    fig.suptitle("Live link on 127.0.0.1 (robot, relay, agent processes) beside the in-process evaluation")
    fig.tight_layout()
    atomic_write_bytes(folder / "live_link.png", figure_png(fig))
    plt.close(fig)
    return text


def main(argv=None) -> dict:
    if argv is None:
        argv = sys.argv[1:]
    if argv and argv[0] == "report":
        print(write_report(argv[1] if len(argv) > 1 else "results/live_link"))
        return {}
    if argv and argv[0] == "make-trace":
        p = argparse.ArgumentParser(prog="teleop_live.py make-trace")
        p.add_argument("out")
        p.add_argument("--n", type=int, default=12500)
        p.add_argument("--seed", type=int, default=0)
        a = p.parse_args(argv[1:])
        rows = make_trace(a.out, n=a.n, seed=a.seed)
        print(f"wrote {a.out}: {len(rows)} delays, median {sorted(rows)[len(rows) // 2]:.1f} ms")
        return {}
    args = parse_args(argv)
    if args.episodes < 1:
        raise ValueError(f"--episodes must be >= 1, got {args.episodes}")
    if args.json:
        parent = Path(args.json).parent
        with contextlib.suppress(OSError):  # runs/eval.json in a fresh checkout: its folder is made
            parent.mkdir(parents=True, exist_ok=True)
        if not parent.is_dir() or not os.access(parent, os.W_OK):
            raise ValueError(f"--json {args.json}: the folder {parent} does not exist or is not writable")
        # the committed live-link runs are 50 episodes each (results/live_link)
        refuse_quick_into_tracked(args.episodes, args.json, published=50, flag="--json")
    link = build_link(args)
    env_kwargs = policy_env_kwargs(args.policy)
    t0 = time.time()
    commit = git_commit("torchrl_teleop/link", "recipes/teleop_live.py")  # at the start: the code that ran
    load_start = os.getloadavg()

    def progress(rec):
        if not args.quiet:
            dog = f" (watchdog: {rec['watchdog_steps']} steps of zero torque)" if rec.get("watchdog_steps") else ""
            print(f"  episode {rec['episode']}: {'success' if rec['success'] else 'failure'} in {rec['steps']} steps"
                  f"{dog}", flush=True)

    def on_term(signum, frame):  # a kill (SIGTERM) stops the three processes as Ctrl-C does
        raise KeyboardInterrupt

    signal.signal(signal.SIGTERM, on_term)
    try:
        res = run_live(args.policy, link, episodes=args.episodes, seed=args.seed, max_steps=args.max_steps,
                       env_kwargs=env_kwargs, host=args.host, paired=not args.no_paired, progress=progress,
                       key_file=args.key_file)
    except KeyboardInterrupt:
        print("interrupted: the three processes were stopped", file=sys.stderr)
        raise SystemExit(130) from None
    if args.compare:
        from torchrl_teleop.link.inprocess import in_process_evaluate

        ip = in_process_evaluate(args.policy, link.without_paired(), episodes=args.episodes, seed=args.seed,
                                 max_steps=args.max_steps, env_kwargs=env_kwargs)
        res["in_process"] = ip
        pairs = list(zip(res["per_episode"], ip["per_episode"]))
        res["paired_agreement"] = {
            "same_outcome": sum(a["success"] == b["success"] for a, b in pairs) / max(len(pairs), 1),
            "same_steps": sum(a["steps"] == b["steps"] for a, b in pairs) / max(len(pairs), 1),
        }
    budget = res["ticks_budget_ms"]
    late = res.pop("agent_send_after_tick_values_ms", None)
    if late:
        res["agent_past_budget"] = sum(v > budget for v in late) / len(late)
        grid = sorted(late)
        picks = [grid[min(len(grid) - 1, int(q * (len(grid) - 1)))] for q in [i / 100 for i in range(101)]]
        res["agent_send_after_tick_cdf"] = {"ms": picks, "cdf": [i / 100 for i in range(101)]}
    res.update(env_kwargs=env_kwargs, loadavg_1_5_15_start=load_start, loadavg_1_5_15_end=os.getloadavg(),
               cpus=os.cpu_count())
    res.update(command="python recipes/teleop_live.py " + " ".join(argv), commit=commit,
               cpu=platform.processor() or platform.machine(), run_wall_s=time.time() - t0,
               finished_utc=time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()))
    if not args.quiet:
        report(res)
    if args.json:
        atomic_write_json(res, args.json)
    return res


if __name__ == "__main__":
    main()
