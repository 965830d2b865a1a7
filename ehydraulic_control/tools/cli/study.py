"""``ehydraulic paper``, ``sweep`` and ``montecarlo``: the paper's figures, pole sweeps and
random-mismatch studies."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from ehydraulic_control.core.defaults import DEFAULT_POLE_RAD_S, DEFAULT_RATE_HZ
from ehydraulic_control.core.integrator import INTEGRATORS
from ehydraulic_control.core.law_registry import default_pid_gains
from ehydraulic_control.core.laws import PIDGains
from ehydraulic_control.core.tuning import cascade_gains
from ehydraulic_control.tools.cli.common import (
    RATE_HZ,
    Command,
    UsageError,
    add_rig,
    as_integer,
    as_number,
    as_pole,
    as_range,
    as_rate,
    bounded,
    refuse_unused,
    rig_of,
)


def _cmd_paper(args: argparse.Namespace) -> int:
    from ehydraulic_control.tools.paper import reproduce

    result = reproduce(args.out, rate=args.rate, duration=args.duration, rig=rig_of(args))
    print("\n".join(result["table"]))
    print(f"Fig. 3: largest |Δx_p| near-IO vs cascade = {result['fig3_max_difference_m']:.2e} m")
    print("wrote " + ", ".join(result["files"]))
    return 0


def _cmd_sweep(args: argparse.Namespace) -> int:
    from ehydraulic_control.tools.sweep import sweep

    if args.vary is None:
        refuse_unused(args, {"factors": "only acts with --vary k_o|k_p|k_v"})
    elif len(args.pole) > 1:
        raise UsageError(f"--vary {args.vary} sweeps one gain around one pole: give --pole "
                         f"A, not a range ({len(args.pole)} poles)")
    poles = args.pole
    factors = args.factors if args.vary else None
    if args.scheduler is not None:
        _check_scheduler(args)
    rows = sweep(poles, rate=args.rate, realistic=args.realistic, structure=args.structure,
                 duration=args.duration, rig=rig_of(args), out=args.out, vary=args.vary,
                 factors=factors, workers=args.workers, scheduler=args.scheduler)
    key = args.vary or "pole"
    print(f"{key:>10} {'max|e| mm':>10} {'RMS mm':>8} {'overshoot %':>12} "
          f"{'saturated %':>12} {'finite':>7} {'accepted':>9} {'|z|':>7}")
    for r in rows:
        print(f"{r[key]:>10.4g} {r['max_abs_error_mm']:>10.4f} {r['rms_error_mm']:>8.4f} "
              f"{r['overshoot_pct']:>12.2f} {r['saturated_pct']:>12.1f} "
              f"{r['finite']!s:>7} {r['accepted']!s:>9} {r['radius']:>7.4f}")
    good = []
    for r in rows:  # the contiguous range from the slowest pole up
        if not (r["finite"] and r["accepted"]):
            break
        good.append(r)
    if good:
        best = min(good, key=lambda r: r["rms_error_mm"])
        print(f"practical range: {key} {good[0][key]:.4g}...{good[-1][key]:.4g} "
              f"(accepted and finite from the lowest up); lowest RMS there at "
              f"{key} = {best[key]:.4g}")
    if args.out:
        print(f"wrote {args.out}/sweep.csv and {args.out}/sweep.png")
    return 0


def _check_scheduler(args: argparse.Namespace) -> None:
    refuse_unused(args, {"workers": "sets the local cluster's size; --scheduler uses the "
                                     "workers that cluster has"})
    if not args.scheduler.startswith(("tcp://", "tls://", "inproc://")):
        raise UsageError(f"--scheduler {args.scheduler!r} must be an address such as "
                         f"tcp://host:8786")


def _add_cluster(p: argparse.ArgumentParser) -> None:
    p.add_argument("--workers", type=as_integer(1, 64, "workers"), default=2,
                   help="the local Dask cluster's worker processes")
    p.add_argument("--scheduler", help="a Dask scheduler to run on, e.g. tcp://host:8786 "
                   "(default: a local cluster on 127.0.0.1)")


def _cmd_montecarlo(args: argparse.Namespace) -> int:
    from ehydraulic_control.tools.montecarlo import METRICS, MISMATCH, montecarlo

    rig = rig_of(args)
    if args.structure == "pid":
        refuse_unused(args, {"pole": "sets the model-based laws; --structure pid takes "
                                      "--pid-p, --pid-i, --pid-ff, --pid-dp"})
        base = default_pid_gains(rig)
        gains = PIDGains(p=base.p if args.pid_p is None else args.pid_p,
                         i=base.i if args.pid_i is None else args.pid_i,
                         ff=base.ff if args.pid_ff is None else args.pid_ff,
                         dp=base.dp if args.pid_dp is None else args.pid_dp)
    else:
        refuse_unused(args, {d: "only acts with --structure pid"
                              for d in ("pid_p", "pid_i", "pid_ff", "pid_dp")})
        gains = cascade_gains(args.pole, rig.m_p)
    if args.scheduler is not None:
        _check_scheduler(args)
    result = montecarlo(args.structure, rig, gains, cases=args.cases, seed=args.seed,
                        reference=args.reference, duration=args.duration, rate=args.rate,
                        workers=args.workers, scheduler=args.scheduler,
                        integrator=args.integrator)
    table = result.table()
    n_bad = int((~result.stable).sum())
    if args.out:
        header = ",".join(["case", *MISMATCH, *METRICS, "stable"])
        from ehydraulic_control.tools.montecarlo import draw

        rows = [",".join([str(k), *(f"{getattr(draw(args.seed, k), m):.6g}" for m in MISMATCH),
                          *(f"{v:.6g}" for v in result.metrics[k])])
                for k in range(args.cases)]
        Path(args.out).write_text(header + "\n" + "\n".join(rows) + "\n")
    if args.json:
        print(json.dumps({"cases": args.cases, "diverged": n_bad, "workers": result.workers,
                          "table": table}, indent=2))
        return 0
    print(f"{args.structure} on {args.cases} random rigs ({', '.join(MISMATCH)} drawn "
          f"uniform; seed {args.seed}), {args.reference}, {args.duration:g} s at "
          f"{args.rate:g} Hz, {result.workers} worker(s): {n_bad} diverged")
    print(f"{'':>18} {'p5':>10} {'p50':>10} {'p95':>10} {'max':>10}")
    for name, q in table.items():
        print(f"{name:>18} " + " ".join(f"{q[k]:>10.4g}" for k in ("p5", "p50", "p95", "max")))
    if args.out:
        print(f"wrote {args.out}")
    return 0


def add_commands(command: Command) -> None:
    """This group's commands, on the parser ``command`` adds them to."""
    pap = command("paper", "the paper's Figs. 3-5 in simulation (PNG + table)", _cmd_paper)
    pap.add_argument("--out", default="runs/paper", help="folder for the figures")
    pap.add_argument("--rate", type=bounded(1000.0, RATE_HZ[1], "Hz"), default=10000.0,
                     help="control rate [Hz]")
    pap.add_argument("--duration", type=bounded(0.0, 2.0, "s", above=True), default=0.4,
                     help="[s]")
    add_rig(pap)

    swp = command("sweep", "error, overshoot, saturation, stability vs pole", _cmd_sweep)
    swp.add_argument("--pole", type=as_range, default="100:400:25",
                     help="START:STOP:STEP [rad/s], or one pole (with --vary: one)")
    swp.add_argument("--vary", choices=("k_o", "k_p", "k_v"),
                     help="sweep this gain by --factors around the rule at --pole")
    swp.add_argument("--factors", type=as_range, default="0.5:4:0.5",
                     help="START:STOP:STEP (with --vary)")
    swp.add_argument("--rate", type=as_rate, default=DEFAULT_RATE_HZ, help="control rate [Hz]")
    swp.add_argument("--realistic", action="store_true",
                     help="150 Hz valve, β_e −20 %%, friction +30 %%")
    swp.add_argument("--structure", default="io_linearizing",
                     choices=("io_linearizing", "cascade"), help="the law")
    swp.add_argument("--duration", type=bounded(0.0, 10.0, "s", above=True), default=0.4,
                     help="[s]")
    swp.add_argument("--out", help="folder for sweep.csv and sweep.png")
    _add_cluster(swp)
    add_rig(swp)

    mc = command("montecarlo", "a structure and its gains on random mismatch draws: "
                 "percentiles (Dask)", _cmd_montecarlo)
    mc.add_argument("--structure", default="io_linearizing",
                    choices=("io_linearizing", "cascade", "pid"), help="the law")
    mc.add_argument("--pole", type=as_pole, default=DEFAULT_POLE_RAD_S,
                    help="all three poles at -A [rad/s] (36), the model-based laws' gains")
    mc.add_argument("--pid-p", type=as_number, help="PID P [A/m] (default: the rig's)")
    mc.add_argument("--pid-i", type=as_number, help="PID I [A/(m·s)]")
    mc.add_argument("--pid-ff", type=as_number, help="PID velocity feedforward [A·s/m]")
    mc.add_argument("--pid-dp", type=as_number, help="PID ΔP stabilisation [A/N]")
    mc.add_argument("--cases", type=as_integer(1, 1_000_000, "cases"), default=200,
                    help="random rigs")
    mc.add_argument("--seed", type=as_integer(0, 2**31 - 1, ""), default=1,
                    help="the draws' seed: case k is drawn from (seed, k)")
    mc.add_argument("--reference", default="tanh_step", choices=("tanh_step", "sine"),
                    help="x_d(t): the 10 mm step or a 5 mm 2 Hz sine")
    mc.add_argument("--duration", type=bounded(0.0, 10.0, "s", above=True), default=0.5,
                    help="[s] per case")
    mc.add_argument("--rate", type=as_rate, default=DEFAULT_RATE_HZ, help="control rate [Hz]")
    mc.add_argument("--integrator", default="rk4", choices=INTEGRATORS,
                    help="the plant's: rk4 (100 µs steps, the reference) or regime (longer "
                         "steps where the friction allows, 1.6-1.7x faster; docs/results.md)")
    _add_cluster(mc)
    mc.add_argument("--out", type=Path, help="CSV of every case: its draws and metrics")
    mc.add_argument("--json", action="store_true", help="machine-readable output")
    add_rig(mc)

