"""The assumptions of the stability argument for ``asmc-improved``, checked on the envelope's runs.

Run on demand: ``python benchmarks/envelope_assumptions.py [--cases N] [--workers W]`` (250 cases, about
2 minutes on 2 cores).  The cases are those of ``scenarios/sweeps/envelope-*-limited.toml`` drawn again
(the same ranges; a Monte-Carlo draw of its own, seeded), run in the direct simulator, which gives the
co-simulation's numbers bit for bit.  For each run it prints what docs/control.md section 8 states as
assumptions and measures:

- ``A22`` (the default law's surface dynamics are stable in channel 2 only where A22 > 0): its minimum and
  the share of samples where it is <= 0 and < 0.2, over the whole run and after the start-up (t >= 2 s);
  its maximum, and channel 2's input gain over the nominal one, A22 I0 / I, which ``gain_bound2`` bounds
  (the boundary layer's widening with the step);
- the weights against their projection bound (``weight_max`` = 20): the largest |W_k|;
- what the network learns against the true uncertainty in the controller's channels: the acceleration the
  robot had, less the one the nominal model expected of the commanded torque (zdot - H0^-1 tau), against
  g_hat, as the RMS of their difference over the steady window [10, 20] s relative to the RMS of the truth;
- the steady RMS position error, as the map measures it, and the torque sign reversals per second in the
  steady window (chattering), at the step given (the map runs at 1 ms only).
"""
from __future__ import annotations

import argparse
import math
import statistics
from multiprocessing import Pool

import numpy as np

from asmc_cosim.fmus.model import simulate
from asmc_cosim.fmus.model.paper import paper_controller
from asmc_cosim.fmus.model.reference import ArcReference
from asmc_cosim.fmus.model.robot import Disturbance, PlantOptions, RobotParams, RobotPlant

REFERENCE_START = (math.cos(math.pi / 4), math.sin(math.pi / 4), 1.46)
TORQUE_LIMIT = 20.0  # N m, the limited maps'
STEP = 1e-3  # s, the default communication step (--step: the envelope's 1 to 5 ms)


def envelope_cases(count: int, seed: int) -> list[dict]:
    """``count`` cases of the declared envelope, half under each disturbance kind."""
    rng = np.random.default_rng(seed)
    cases = []
    for k in range(count):
        if k % 2 == 0:
            disturbance = dict(constant=(rng.uniform(-1.5, 1.5), rng.uniform(-6.0, 6.0)))
        else:
            omega = rng.uniform(0.5, 5.0)
            disturbance = dict(amplitude=(rng.uniform(0.0, 4.0), rng.uniform(0.0, 4.0)), omega=(omega, omega),
                               phase=(0.0, -0.5 * math.pi))
        radius, angle = 2.0 * math.sqrt(rng.uniform()), rng.uniform(0.0, 2.0 * math.pi)
        start = (REFERENCE_START[0] + radius * math.cos(angle), REFERENCE_START[1] + radius * math.sin(angle),
                 REFERENCE_START[2] + rng.uniform(-0.5 * math.pi, 0.5 * math.pi))
        cases.append(dict(m=rng.uniform(6.0, 18.0), I=rng.uniform(1.25, 3.75), disturbance=disturbance,
                          start=start, v=rng.uniform(2.5, 10.0), kind="constant" if k % 2 == 0 else "sinusoidal"))
    return cases


def check(case: dict, step: float = STEP) -> dict:
    """The assumptions' figures of one run of asmc-improved at communication step ``step`` [s]."""
    plant = RobotPlant(params=RobotParams(m=case["m"], I=case["I"]), disturbance=Disturbance(**case["disturbance"]),
                       options=PlantOptions(torque_limit=TORQUE_LIMIT), initial_state=(*case["start"], 0.0, 0.0))
    controller = paper_controller("asmc-improved")
    run = simulate(plant, controller, ArcReference(v=case["v"], w=-0.02 * case["v"]), 20.0, step)
    t, a22 = run.time, run["A22"]
    after = t >= 2.0
    (h11, h12), (h21, h22) = controller._H0
    det = h11 * h22 - h12 * h21
    tau_l, tau_r = run["tau_l"], run["tau_r"]
    expected = ((h22 * tau_l - h12 * tau_r) / det, (-h21 * tau_l + h11 * tau_r) / det)  # H0^-1 tau
    steady = (t >= 10.0)[:-1]
    learned = []
    for channel, (signal, g_hat) in enumerate((("v", "g_hat1"), ("w", "g_hat2"))):
        truth = np.diff(run[signal]) / step - expected[channel][:-1]
        miss = run[g_hat][:-1] - truth
        learned.append(float(np.sqrt(np.mean(miss[steady] ** 2)) / max(np.sqrt(np.mean(truth[steady] ** 2)), 1e-12)))
    error = run["position_error"][t >= 10.0]
    # torque sign reversals per second in the steady window, the more reversing wheel: chattering
    reversals = max(int(np.sum(np.diff(np.sign(run[name][t >= 10.0])) != 0)) for name in ("tau_l", "tau_r")) / 10.0
    return dict(reversals_per_s=reversals, kind=case["kind"], a22_min=float(a22.min()), a22_min_after=float(a22[after].min()),
                a22_max=float(a22.max()), input_gain2=float(a22.max()) * controller.params.I0 / case["I"],
                a22_nonpositive=float(np.mean(a22 <= 0.0)), a22_below_02=float(np.mean(a22 < 0.2)),
                weights_max=float(max(run["W_norm1"].max(), run["W_norm2"].max())),
                learned_miss=learned, steady_rms_m=float(np.sqrt(np.mean(error ** 2))))


def _row(name: str, values: list[float], low_is_bad: bool = False) -> str:
    """Median, the 95th percentile on the bad side (the 5th where low values are the bad ones), and the worst."""
    bad = np.percentile(values, 5 if low_is_bad else 95)
    worst = min(values) if low_is_bad else max(values)
    return (f"{name:58s} median {statistics.median(values):10.4g}   {'p5 ' if low_is_bad else 'p95'} {bad:10.4g}   "
            f"worst {worst:10.4g}")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--cases", type=int, default=250)
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--seed", type=int, default=36)
    parser.add_argument("--step", type=float, default=STEP, help="communication step [s] (default 0.001)")
    args = parser.parse_args()
    with Pool(args.workers) as pool:
        results = pool.starmap(check, [(case, args.step) for case in envelope_cases(args.cases, args.seed)],
                               chunksize=1)
    print(f"asmc-improved, {len(results)} envelope cases, {TORQUE_LIMIT:g} N m torque limit, direct simulator, "
          f"{args.step * 1e3:g} ms step")
    print(f"runs with A22 <= 0 at some sample: {sum(r['a22_min'] <= 0 for r in results)}; after 2 s: "
          f"{sum(r['a22_min_after'] <= 0 for r in results)}")
    print(_row("min A22 over the run", [r["a22_min"] for r in results], low_is_bad=True))
    print(_row("min A22 after 2 s", [r["a22_min_after"] for r in results], low_is_bad=True))
    print(_row("max A22 over the run", [r["a22_max"] for r in results]))
    print(_row("channel 2's input gain bound, max A22 x I0 / I", [r["input_gain2"] for r in results]))
    print(_row("share of samples with A22 <= 0", [r["a22_nonpositive"] for r in results]))
    print(_row("share of samples with A22 < 0.2", [r["a22_below_02"] for r in results]))
    print(_row("largest |W_k| (projection bound 20)", [r["weights_max"] for r in results]))
    for kind in ("constant", "sinusoidal"):
        chosen = [r for r in results if r["kind"] == kind]
        for channel in (0, 1):
            print(_row(f"{kind}: steady RMS(g_hat{channel + 1} - truth) / RMS(truth)",
                       [r["learned_miss"][channel] for r in chosen]))
    print(_row("steady RMS position error [m]", [r["steady_rms_m"] for r in results]))
    print(_row("steady torque sign reversals per second", [r["reversals_per_s"] for r in results]))
    lost = [r for r in results if r["steady_rms_m"] > 1.0]
    minima = ", ".join(f"{r['a22_min_after']:.3g}" for r in lost) or "-"
    print(f"lost (steady RMS > 1 m): {len(lost)}; their min A22 after 2 s: {minima}")


if __name__ == "__main__":
    main()
