"""Benchmark of the leg kinematics: closed-form IK and FK against a generic numeric baseline.

What it measures, all in one run, on one CPU core (the process pins itself to CPU 0 where
``os.sched_setaffinity`` exists):

- batched IK ``LegKinematics.inverse`` with the limit-aware branch choice, in targets/s
  (best of 3) over 1,000,000 reachable targets (random joint angles within the limits put
  through FK): with the envelope off, with it on, and over 1,000,000 uniform targets in a
  box around the workspace (many unreachable), with the fraction solved;
- single-target IK ``inverse_one`` in us per call (timeit over many distinct targets), and
  the full ``inverse`` on one (3,) target beside the same target as a batch of one;
- FK: batched ``forward`` (ns per target over 1M), ``forward_one`` (us per call) and
  ``forward`` on one target (us per call);
- the largest round-trip error (mm, Euclidean) of each method, measured with the
  description's 4x4 chain ``forward_chain`` as the reference;
- baselines: numeric least-squares IK with ``scipy.optimize.least_squares`` (residual
  FK(q) - p, bounds = joint limits, start = home) on 2,000 of the same targets, and the
  generic numpy chain ``forward_chain`` as the FK baseline.

It ends with a table of the figures next to their goals (met / not met) and a few published
figures of other libraries, quoted for context, not measured here. It is a benchmark, not a
test: nothing is asserted. It takes well under a minute.

Run it from the repository root:

    .venv/bin/python benchmarks/ik.py
"""

from __future__ import annotations

import os

# one core, one thread: set before numpy is imported so no BLAS pool starts
for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

PINNED = None
if hasattr(os, "sched_setaffinity"):
    try:
        os.sched_setaffinity(0, {0})
        PINNED = sorted(os.sched_getaffinity(0))
    except OSError:
        PINNED = None

import gc  # noqa: E402
import platform  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402
import timeit  # noqa: E402
from pathlib import Path  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import numpy as np  # noqa: E402
import scipy  # noqa: E402
from scipy.optimize import least_squares  # noqa: E402

from leg import LegKinematics  # noqa: E402
from leg.kinematics import STATUS_NAMES  # noqa: E402

N_BATCH = 1_000_000  # targets per batched run
REPEAT = 3  # batched runs: best of
N_SINGLE = 20_000  # distinct targets per single-call timing pass
N_CHAIN = 100_000  # targets for the batched forward_chain baseline (it keeps 4x4 frames)
N_SCIPY = 2_000  # numeric least-squares solves
SCIPY_OK_MM = 1e-6  # a numeric solve counts as a success below this error
SEED = 20240601

GOAL_BATCH = 5e6  # targets/s
GOAL_SINGLE_US = 3.0
GOAL_API_ONE_US = 10.0  # `inverse` on one (3,) target, with every check and the IKResult
GOAL_FK_US = 1.0
GOAL_ERR_MM = 1e-9

QUOTED = [  # published figures, quoted as given, not measured here
    ("roboticstoolbox C++ ik_LM", "28 us per solve, 4e-4 mm error"),
    ("ikpy", "3.4 ms per solve, 84% success"),
]


# --- helpers ----------------------------------------------------------------------------------


def best_of(fn, repeat=REPEAT):
    """Smallest wall time (s) of ``repeat`` calls of fn, garbage collector off; and fn's last result."""
    times, out = [], None
    for _ in range(repeat):
        gc.collect()
        gc.disable()
        try:
            t0 = time.perf_counter()
            out = fn()
            times.append(time.perf_counter() - t0)
        finally:
            gc.enable()
    return min(times), out


def per_call_us(stmt: str, env: dict, n_calls: int, repeat: int = 5) -> float:
    """us per call of a loop statement that makes n_calls calls (timeit, best of repeat)."""
    t = timeit.Timer(stmt, globals=env).repeat(repeat=repeat, number=1)
    return min(t) / n_calls * 1e6


def chain_fk(k: LegKinematics, q: np.ndarray, chunk: int = 100_000) -> np.ndarray:
    """The reference FK (the description's 4x4 chain), in chunks to bound its memory."""
    q = np.asarray(q, dtype=float).reshape(-1, 3)
    out = np.empty_like(q)
    for s in range(0, len(q), chunk):
        out[s:s + chunk] = k.forward_chain(q[s:s + chunk])
    return out


def roundtrip_mm(k: LegKinematics, angles: np.ndarray, targets: np.ndarray) -> np.ndarray:
    """Euclidean distance (mm) between the reference FK of the angles and the targets."""
    return np.linalg.norm(chain_fk(k, angles) - np.asarray(targets).reshape(-1, 3), axis=-1)


def fmt_err(e: float) -> str:
    return f"{e:.2e} mm"


def cpu_name() -> str:
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or "unknown CPU"


def section(title: str) -> None:
    print()
    print(title)
    print("-" * len(title))


# --- the benchmark ----------------------------------------------------------------------------


def main() -> None:
    t_start = time.perf_counter()
    summary = []  # (what, measured text, goal text, met: bool | None)

    print("quadarm leg kinematics benchmark (benchmarks/ik.py)")
    print(f"python {platform.python_version()}, numpy {np.__version__}, scipy {scipy.__version__}")
    print(f"cpu: {cpu_name()} ({os.cpu_count()} logical CPUs on the machine)")
    if PINNED is not None:
        print(f"pinned to CPU {','.join(map(str, PINNED))} with os.sched_setaffinity: every figure is one core, one thread")
    else:
        print("NOT pinned: os.sched_setaffinity is not available here (figures may use whatever core the OS picks)")

    k = LegKinematics()
    L = k.planar
    print(f"leg '{k.name}': r0={L.r0:.2f} z0={L.z0:.2f} l1={L.l1:.2f} l2={L.l2:.2f} mm, "
          f"limits {np.degrees(k.lo).round(1).tolist()}..{np.degrees(k.hi).round(1).tolist()} deg, "
          f"home {np.degrees(k.home).round(1).tolist()} deg")

    rng = np.random.default_rng(SEED)
    q_true = rng.uniform(k.lo, k.hi, (N_BATCH, 3))
    targets = k.forward(q_true)  # reachable within the limits by construction
    reach = L.r0 + L.l1 + L.l2
    box_lo = np.array([-reach, -reach, L.z0 - (L.l1 + L.l2)])
    box_hi = np.array([reach, reach, L.z0 + (L.l1 + L.l2)])
    box_targets = rng.uniform(box_lo, box_hi, (N_BATCH, 3))

    # -- batched IK --------------------------------------------------------------------------
    section(f"Batched IK: k.inverse(p), {N_BATCH:,} targets, best of {REPEAT}")

    t, r = best_of(lambda: k.inverse(targets, envelope=False))
    rate = N_BATCH / t
    err = roundtrip_mm(k, r.angles[r.ok], targets[r.ok])
    e_off = float(err.max())
    print(f"envelope off, reachable targets: {t * 1e3:8.1f} ms  {rate / 1e6:6.2f} M targets/s  "
          f"({t / N_BATCH * 1e9:.0f} ns/target)  solved {r.ok.mean():.4%}  max round trip {fmt_err(e_off)}")
    summary.append(("batched IK, envelope off (1M reachable)", f"{rate / 1e6:.2f} M targets/s",
                    f">= {GOAL_BATCH / 1e6:g} M/s", rate >= GOAL_BATCH))
    summary.append(("  round-trip error", fmt_err(e_off), f"<= {GOAL_ERR_MM:g} mm", e_off <= GOAL_ERR_MM))
    del r, err

    t, r = best_of(lambda: k.inverse(targets, envelope=True))
    rate = N_BATCH / t
    ok = r.ok.reshape(-1)
    solved_t = r.targets.reshape(-1, 3)[ok]
    err = roundtrip_mm(k, r.angles.reshape(-1, 3)[ok], solved_t)
    e_on = float(err.max())
    counts = np.bincount(r.status.reshape(-1).astype(np.int64), minlength=len(STATUS_NAMES))
    breakdown = ", ".join(f"{STATUS_NAMES[i]} {c / N_BATCH:.2%}" for i, c in enumerate(counts) if c)
    print(f"envelope on,  reachable targets: {t * 1e3:8.1f} ms  {rate / 1e6:6.2f} M targets/s  "
          f"({t / N_BATCH * 1e9:.0f} ns/target)  solved {ok.mean():.4%}  max round trip {fmt_err(e_on)}")
    print(f"    status: {breakdown}; clamped by the envelope {r.clamped.mean():.2%} "
          "(round trip measured to the target after the clamp)")
    summary.append(("batched IK, envelope on (1M reachable)", f"{rate / 1e6:.2f} M targets/s",
                    "(no goal: + envelope, capsules)", None))
    summary.append(("  round-trip error", fmt_err(e_on), f"<= {GOAL_ERR_MM:g} mm", e_on <= GOAL_ERR_MM))
    del r, err, solved_t, ok

    t, r = best_of(lambda: k.inverse(box_targets, envelope=False))
    rate = N_BATCH / t
    err = roundtrip_mm(k, r.angles[r.ok], box_targets[r.ok])
    e_box = float(err.max())
    counts = np.bincount(r.status.astype(np.int64), minlength=len(STATUS_NAMES))
    breakdown = ", ".join(f"{STATUS_NAMES[i]} {c / N_BATCH:.2%}" for i, c in enumerate(counts) if c)
    print(f"envelope off, uniform box:       {t * 1e3:8.1f} ms  {rate / 1e6:6.2f} M targets/s  "
          f"({t / N_BATCH * 1e9:.0f} ns/target)  solved {r.ok.mean():.2%}  max round trip {fmt_err(e_box)}")
    print(f"    box {box_lo.round(1).tolist()}..{box_hi.round(1).tolist()} mm; status: {breakdown}")
    summary.append((f"batched IK, envelope off (1M box, {r.ok.mean():.1%} solved)", f"{rate / 1e6:.2f} M targets/s",
                    f">= {GOAL_BATCH / 1e6:g} M/s", rate >= GOAL_BATCH))
    summary.append(("  round-trip error", fmt_err(e_box), f"<= {GOAL_ERR_MM:g} mm", e_box <= GOAL_ERR_MM))
    del r, err

    # -- single-target IK --------------------------------------------------------------------
    section(f"Single-target IK: k.inverse_one(x, y, z), timeit over {N_SINGLE:,} distinct targets, best of 5")
    sample_p = targets[:N_SINGLE]
    sample_q = q_true[:N_SINGLE]
    T = [tuple(v) for v in sample_p.tolist()]  # plain floats, as a caller would pass them
    Q = [tuple(v) for v in sample_q.tolist()]

    def _noop(x, y, z):
        return None

    env = {"T": T, "Q": Q, "inv": k.inverse_one, "fwd1": k.forward_one, "noop": _noop}
    us_inv1 = per_call_us("for x, y, z in T: inv(x, y, z)", env, len(T))
    us_loop = per_call_us("for x, y, z in T: noop(x, y, z)", env, len(T))
    sol1 = np.array([k.inverse_one(*p) for p in T])
    e_inv1 = float(roundtrip_mm(k, sol1, sample_p).max())
    batch = k.inverse(sample_p, envelope=False).angles
    agree = float(np.abs(sol1 - batch).max())
    print(f"inverse_one: {us_inv1:.3f} us/call  max round trip {fmt_err(e_inv1)}  "
          f"(max |q - batch q| {agree:.1e} rad; a Python call to an empty function costs {us_loop:.3f} us of that)")
    summary.append(("single-target IK inverse_one", f"{us_inv1:.2f} us/call", f"<= {GOAL_SINGLE_US:g} us",
                    us_inv1 <= GOAL_SINGLE_US))
    summary.append(("  round-trip error", fmt_err(e_inv1), f"<= {GOAL_ERR_MM:g} mm", e_inv1 <= GOAL_ERR_MM))

    # the full API on one target (limits, envelope, IKResult): its scalar path against the same
    # target as a batch of one (the array path every target took without the scalar one)
    # targets the envelope leaves as they are (where a walking foot is) take the scalar path; the
    # others (clamped, refused, unsolved) the array path, which says why
    n_api = 5_000
    plain = [p for p in T if k.inverse_checked_one(*p, k.home.tolist()) is not None][:n_api]
    other = [p for p in T if k.inverse_checked_one(*p, k.home.tolist()) is None][:n_api]
    env["PA"] = [np.array(p) for p in plain]
    env["PB"] = [np.array([p]) for p in plain]
    env["PO"] = [np.array(p) for p in other]
    env["ik"] = k.inverse
    us_api_one = per_call_us("for p in PA: ik(p)", env, len(plain))
    us_api_batch1 = per_call_us("for p in PB: ik(p)", env, len(plain), repeat=3)
    us_api_other = per_call_us("for p in PO: ik(p)", env, len(other), repeat=3)
    print(f"inverse, one target the envelope leaves as it is: {us_api_one:.2f} us/call; the same target as a "
          f"batch of one: {us_api_batch1:.1f} us/call ({us_api_batch1 / us_api_one:.0f}x); a target it clamps or "
          f"refuses, or out of reach: {us_api_other:.1f} us/call ({len(plain) / (len(plain) + len(other)):.0%} "
          f"of these targets are of the first kind)")
    summary.append(("IK inverse, one target (limits, envelope)", f"{us_api_one:.2f} us/call "
                    f"(batch of one {us_api_batch1:.0f} us)", f"<= {GOAL_API_ONE_US:g} us", us_api_one <= GOAL_API_ONE_US))

    # -- FK ------------------------------------------------------------------------------------
    section("FK, errors against the description's 4x4 chain (k.forward_chain)")
    t, fk = best_of(lambda: k.forward(q_true))
    ns_fk = t / N_BATCH * 1e9
    e_fk = float(np.linalg.norm(fk - chain_fk(k, q_true), axis=-1).max())
    print(f"forward, batch of {N_BATCH:,}: {t * 1e3:.1f} ms, {ns_fk:.1f} ns/target  max error {fmt_err(e_fk)}")
    del fk

    us_fwd1 = per_call_us("for a, b, c in Q: fwd1(a, b, c)", env, len(Q))
    fwd1 = np.array([k.forward_one(*q) for q in Q])
    e_fwd1 = float(np.linalg.norm(fwd1 - chain_fk(k, sample_q), axis=-1).max())
    print(f"forward_one:           {us_fwd1:.3f} us/call  max error {fmt_err(e_fwd1)}  (over {N_SINGLE:,} poses)")

    n_one = 5_000
    QA = list(sample_q[:n_one])  # (3,) arrays
    env["QA"] = QA
    env["fwd"] = k.forward
    us_fwd_one_target = per_call_us("for q in QA: fwd(q)", env, n_one)
    e_fwd_one_target = float(max(np.linalg.norm(k.forward(q) - k.forward_chain(q)) for q in QA[:1000]))
    print(f"forward, one target:   {us_fwd_one_target:.3f} us/call  max error {fmt_err(e_fwd_one_target)}  "
          "(the batch API on a (3,) array, for comparison)")

    summary.append(("FK forward_one", f"{us_fwd1:.3f} us/call", f"<= {GOAL_FK_US:g} us", us_fwd1 <= GOAL_FK_US))
    summary.append(("FK forward, batch of 1M", f"{ns_fk:.1f} ns/target", f"<= {GOAL_FK_US:g} us", ns_fk * 1e-3 <= GOAL_FK_US))
    summary.append(("FK forward, one target", f"{us_fwd_one_target:.2f} us/call", "(comparison)", None))
    summary.append(("  FK error (forward / forward_one)", fmt_err(max(e_fk, e_fwd1, e_fwd_one_target)),
                    f"<= {GOAL_ERR_MM:g} mm", max(e_fk, e_fwd1, e_fwd_one_target) <= GOAL_ERR_MM))

    # -- baselines ------------------------------------------------------------------------------
    section("Baselines: generic methods on the same leg")
    qc = q_true[:N_CHAIN]
    t, _ = best_of(lambda: k.forward_chain(qc))
    ns_chain = t / N_CHAIN * 1e9
    n_chain_one = 2_000
    env["QC"] = QA[:n_chain_one]
    env["chain"] = k.forward_chain
    us_chain_one = per_call_us("for q in QC: chain(q)", env, n_chain_one, repeat=3)
    print(f"numpy FK through the generic chain (forward_chain): batch of {N_CHAIN:,}: {ns_chain:.0f} ns/target "
          f"({ns_chain / ns_fk:.0f}x forward); one target: {us_chain_one:.1f} us/call ({us_chain_one / us_fwd1:.0f}x forward_one)")

    lo, hi, x0 = k.lo, k.hi, np.asarray(k.home, dtype=float)
    fwd_one = k.forward_one
    sp = targets[:N_SCIPY]
    q_ls = np.empty((N_SCIPY, 3))
    nfev = np.empty(N_SCIPY)
    gc.collect()
    t0 = time.perf_counter()
    for i in range(N_SCIPY):
        p = sp[i]

        def residual(q, p=p):
            return np.array(fwd_one(q[0], q[1], q[2])) - p

        res = least_squares(residual, x0, bounds=(lo, hi))
        q_ls[i] = res.x
        nfev[i] = res.nfev
    t_ls = time.perf_counter() - t0
    us_ls = t_ls / N_SCIPY * 1e6
    e_ls = roundtrip_mm(k, q_ls, sp)
    succ = float((e_ls < SCIPY_OK_MM).mean())
    print(f"scipy.optimize.least_squares (trf, 2-point Jacobian, default tolerances; residual forward_one(q) - p, "
          f"bounds = joint limits, start = home), {N_SCIPY:,} of the reachable targets:")
    print(f"    {us_ls:.0f} us/solve ({us_ls / us_inv1:.0f}x inverse_one), {nfev.mean():.1f} residual evaluations/solve, "
          f"success (error < {SCIPY_OK_MM:g} mm) {succ:.1%}, error max {fmt_err(float(e_ls.max()))}, "
          f"median {fmt_err(float(np.median(e_ls)))}")
    summary.append(("baseline: scipy least_squares IK", f"{us_ls:.0f} us/solve", "(baseline)", None))
    summary.append((f"  success {succ:.1%}; max error", fmt_err(float(e_ls.max())), "(baseline)", None))
    summary.append(("baseline: forward_chain, one target", f"{us_chain_one:.1f} us/call", "(baseline)", None))
    summary.append((f"baseline: forward_chain, batch of {N_CHAIN // 1000}k", f"{ns_chain:.0f} ns/target", "(baseline)", None))

    # -- summary ----------------------------------------------------------------------------------
    section("Summary (measured in this run, one core)")
    w0 = max(len(s[0]) for s in summary) + 2
    w1 = max(len(s[1]) for s in summary) + 2
    w2 = max(len(s[2]) for s in summary) + 2
    print(f"{'':{w0}}{'measured':{w1}}{'goal':{w2}}")
    for what, measured, goal, met in summary:
        print(f"{what:{w0}}{measured:{w1}}{goal:{w2}}{'' if met is None else ('met' if met else 'not met')}")
    print()
    print("Known figures of other libraries (quoted, not measured here):")
    for name, text in QUOTED:
        print(f"  {name}: {text}")
    print()
    print(f"total run time {time.perf_counter() - t_start:.1f} s")


if __name__ == "__main__":
    main()
