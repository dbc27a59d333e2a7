"""Write the notebooks from their cell sources and execute them in place.

    python tools/make_notebooks.py            # all notebooks, full size
    python tools/make_notebooks.py 01         # only those whose name contains "01"

The committed notebooks carry their outputs so they read on the web; the test
suite executes them again at reduced size (IDAPBC_NOTEBOOK_FAST=1).
"""

import sys
from pathlib import Path

import nbformat
from nbclient import NotebookClient

ROOT = Path(__file__).resolve().parents[1]
NB = ROOT / "notebooks"

REPRODUCE = [
    (
        "md",
        """# Reproducing the experiment of Sandoval, Kelly & Santibáñez (2011)

IDA-PBC of the Furuta pendulum with Dahl friction compensation, in the **sampled-data twin** of the rig:
the control law runs every 2.5 ms on quantised encoder readings, velocities come from backward differences,
the torque is held over the sample and saturated at 4 N·m, and the plant (with Dahl friction σ0 = 2764 N·m/rad,
fc = 0.745 N·m, fv = 0.144 N·m·s/rad) is integrated between samples.

Desired arm position qd1 = −90°, start at rest with the pendulum 10° from upright, 20 s, with and without the
friction compensation (the paper's Figs. 3–6).

**Data:** none measured; every trajectory here is simulated by the package (the paper's Table I rig and friction unless stated). Run it: `pip install ".[notebooks]" && jupyter lab notebooks/` from the checkout.""",
    ),
    (
        "code",
        """%matplotlib inline
import math, os
import jax
jax.config.update("jax_enable_x64", True)
import numpy as np
from IPython.display import display
import idapbc_jax as ij
from idapbc_jax.plots import plot_reproduction, plot_trajectory

FAST = bool(os.environ.get("IDAPBC_NOTEBOOK_FAST"))  # the test suite runs a shorter experiment
DURATION = 8.0 if FAST else ij.PAPER_DURATION
print("duration", DURATION, "s")""",
    ),
    (
        "md",
        """## The design, computed from the parameters

ε, the k3 bound and the admissible interval are computed from Table I — the paper prints ε = 0.45 rad,
but its own formula gives 0.547 rad (see `SPEC.md`).""",
    ),
    (
        "code",
        """rep = ij.design_report(ij.Rig(), ij.Gains())
print(f"epsilon = {rep['epsilon_rad']:.4f} rad = {rep['epsilon_deg']:.2f} deg")
print(f"k3 bound (delta = 0.15) = {rep['k3_bound']:.4f}, k3 = {rep['A3']['k3']}")
print("q2 interval of (A3) [deg]:", np.round(rep['guaranteed_q2_interval_deg'], 2))
print("Md > 0 on q2 [deg]:", np.round(rep['md_positive_q2_interval_deg'], 2))""",
    ),
    ("md", "## The experiment, with and without compensation"),
    (
        "code",
        """result = ij.reproduce_experiment(duration=DURATION)
for case in ("uncompensated", "compensated"):
    s = result["summary"][case]
    print(f"{case:>14}: q1 mean error {s['q1_mean_error_deg']:+.3f} deg, q1 p-p {s['q1_peak_to_peak_deg']:.3f} deg, "
          f"q2 p-p {s['q2_peak_to_peak_deg']:.3f} deg (last 5 s), max|u| {s['u_max']:.2f} N m")
unc, comp = result["summary"]["uncompensated"], result["summary"]["compensated"]
# the headline, checked whenever the notebook runs: the compensation removes the limit cycle
assert unc["q1_peak_to_peak_deg"] > 2 * comp["q1_peak_to_peak_deg"], (unc, comp)  # 20x at 20 s, 3.6x at 8 s
assert comp["u_max"] <= 4.0 + 1e-9 and comp["finite"]""",
    ),
    (
        "code",
        """figs = plot_reproduction(result, float(ij.Experiment().qd1))  # Figs. 3-6 and the overview, as Figures
display(figs["overview"])""",
    ),
    (
        "md",
        """Without compensation both joints keep oscillating (a friction-induced limit cycle); with it they settle
near the desired position with a small residual, which — as the authors suspected — comes from the sampling
and the velocity estimate: with ideal sensors the residual shrinks (below).""",
    ),
    (
        "code",
        """ideal = ij.Experiment(counts_arm=None, counts_pendulum=None)
tab = ij.simulate(ij.System(), ideal, ij.PAPER_START, DURATION, mode="sampled")
s = ij.summarize(tab, float(ideal.qd1))
print(f"ideal encoders, compensated: q1 p-p {s['q1_peak_to_peak_deg']:.3f} deg, q2 p-p {s['q2_peak_to_peak_deg']:.3f} deg")""",
    ),
    (
        "md",
        """## The certificate in continuous time

Along the continuous closed loop (no saturation), Hd_total = Hd + ½σ0 z̃² never increases and its rate is
−kv([Md⁻¹p]_1)² − σ0²(|q̇1|/fc) z̃².""",
    ),
    (
        "code",
        """sysm, exp = ij.System(), ij.Experiment(saturate=False)
cont = ij.simulate(sysm, exp, ij.PAPER_START, 5.0, mode="continuous")
print("max increase of Hd_total between outputs:", np.diff(cont["Hd"]).max())
assert np.diff(cont["Hd"]).max() <= 1e-9  # the certificate: Hd_total never increases
display(plot_trajectory(cont, title="continuous time, no saturation", qd1=float(exp.qd1)))""",
    ),
]

TUNE = [
    (
        "md",
        """# Tuning the gains in batch, inside the admissible set

The cost (see `tuning/_objective.py`) integrates the squared errors of q1 − qd1 and q2 − π and the torque,
adds the time in saturation and a penalty for starts that do not converge, over a batch of starts rolled
out by `jax.vmap` in the sampled-data twin. The gains are a smooth image of free parameters, so every iterate
satisfies (A1), (A3) (δ = 0.15), kp > 0 and kv > 0. Training replaces the encoders' rounding by one count of
dither (its derivative is not zero) and uses 5 plant sub-steps; everything is evaluated on the exact twin.

**Data:** none measured; every trajectory here is simulated by the package (the paper's Table I rig and friction unless stated). Run it: `pip install ".[notebooks]" && jupyter lab notebooks/` from the checkout.""",
    ),
    (
        "code",
        """%matplotlib inline
import os, math
import jax
jax.config.update("jax_enable_x64", True)
import numpy as np
from IPython.display import display
import idapbc_jax as ij
from idapbc_jax.doa import RandomStarts, initial_states
import tuning as tn

FAST = bool(os.environ.get("IDAPBC_NOTEBOOK_FAST"))
STEPS, ICS, TEST, HORIZON = (2, 2, 4, 1.0) if FAST else (8, 8, 32, 5.0)
system, exp = ij.System(), ij.Experiment()
def starts(n, stream):  # the default training box, as deviations from the equilibrium; one named stream each
    box = RandomStarts(tn.TRAINING_RANGES, n=n, seed=tn.stream_seed(0, stream), relative=True)
    return initial_states(system, box.points(exp))
train, test = starts(ICS, "training_starts"), starts(TEST, "held_out_starts")""",
    ),
    (
        "code",
        """settings = tn.TuneSettings(
    optimiser=tn.OptimiserSettings(steps=STEPS, learning_rate=0.05),
    objective=tn.ObjectiveSettings(horizon=HORIZON),
    robustness=tn.Robustness(tn.PlantSpread(friction=(0.2, 0.2, 0.2))),  # nominal, all -20 %, all +20 %
)
res = tn.tune(system, exp.replace(substeps=5), train, settings, progress=lambda m: None)
print("tuned:", {k: round(v, 4) for k, v in res.tuned.as_dict().items()})
margins = tn.constraint_margins(system.rig, res.tuned, settings.constraints)
print("margins:", {k: round(v, 4) for k, v in margins.items()})
assert all(v > 0 for v in margins.values())  # the tuned gains are admissible""",
    ),
    (
        "code",
        """n = ij.sample_count(HORIZON, exp.sample_period)
def held_out(g, scale=1.0):
    fr = ij.Dahl(sigma0=2764 * scale, fc=0.745 * scale, fv=0.144 * scale)
    return tn.cost_report(ij.System(friction=fr, gains=g, model_friction=ij.Dahl()), exp, test, n)["mean_cost"]
for scale in (1.0, 0.9, 1.1):  # not the training draws (x0.8, x1.2)
    a, b = held_out(res.initial, scale), held_out(res.tuned, scale)
    print(f"plant friction x{scale}: held-out cost Table I {a:.4f} -> tuned {b:.4f} ({100 * (1 - b / a):.0f} % lower)")
    assert b < a  # the headline: lower on starts and frictions it was not tuned on""",
    ),
    (
        "code",
        """display(tn.plot_cost_history(res.history))
runs = {label: np.asarray(jax.vmap(lambda x0, g=g: ij.rollout(system.replace(gains=g), exp, x0, n).x)(test[:4]))
        for label, g in (("Table I gains", res.initial), ("tuned gains", res.tuned))}
display(tn.plot_responses(np.arange(n) * exp.sample_period, runs, float(exp.qd1)))""",
    ),
    (
        "md",
        """## Accuracy against certified reach: a Pareto front

`tuning.pareto_tune` tunes several weightings of the tracking cost and the certified reach (the (q2, q̇2)
area of the Lyapunov estimate L_V(c*), differentiable in the gains) at once: one `jax.vmap` of the gradient
over the weight vectors. Each point is then judged on the held-out starts; the paper's gains are marked.""",
    ),
    (
        "code",
        """from idapbc_jax.doa import GridStarts, domain_of_attraction
POINTS, PSTEPS = (3, 2) if FAST else (8, 15)
front = tn.pareto_tune(system, exp.replace(substeps=5), train, test, ("accuracy", "reach"), POINTS,
                       tn.ParetoSettings(tn.OptimiserSettings(steps=PSTEPS), tn.ObjectiveSettings(horizon=HORIZON)),
                       progress=lambda m: None, evaluation=exp)
print(f"{POINTS} points in {front.seconds:.0f} s; Table I: accuracy {front.initial['accuracy']:.4f}, reach {front.initial['reach']:.3f}")
for i, (w, v) in enumerate(zip(front.weights, front.values)):
    print(f"point {i}: weights {np.round(w, 2)}  accuracy {v[0]:.4f}  reach {v[1]:.3f} rad^2/s")
assert front.dominated  # the headline: tuned points beat the paper's gains in both objectives
display(tn.plot_pareto_front(front))""",
    ),
    ("md", "## The domain of attraction of two points of the front (sampled twin, q2 × q̇2 at rest)"),
    (
        "code",
        """grid = GridStarts({"q2": (math.radians(150), math.radians(210), 7 if FAST else 31), "dq2": (-4.0, 4.0, 5 if FAST else 25)})
picks = {"most accurate": 0, "most reach": len(front.gains) - 1}
studies = {name: domain_of_attraction(system.replace(gains=front.gains[i]), exp, grid, duration=3.0 if FAST else 8.0)
           for name, i in picks.items()}
for name, st in studies.items():
    print(f"{name:14s}: {st.summary['fraction_converged']:.1%} of the grid converged, "
          f"c* = {st.summary['lyapunov_level']:.4f} J")
    display(st.figures()["doa_q2_dq2"])""",
    ),
]

IDENTIFY = [
    (
        "md",
        """# Identifying the Dahl friction by gradient descent through the simulator

1. A log from the **sampled-data twin**: the rig in open loop, driven by the excitation profile of
   `idapbc excite` (presliding, slow reversals, sliding), with encoder quantisation and noise. The plant's
   friction (σ0 = 2000, fc = 0.6, fv = 0.2) is not the paper's, and the fit starts from the paper's values.
2. The **EMPS benchmark**'s measured log (a real prismatic drive): the joint model fitted on the
   benchmark protocol's own criterion (the whole log's free run), beside the benchmark's published reference.

The fit is multiple shooting: windows of the log, each simulated from its own estimated start state, with
L-BFGS and a Gauss–Newton polish; standard errors from the Gauss–Newton information.

**Data:** part 1 simulates its log here (no file needed). Part 2 reads `DATA_EMPS.mat` of the EMPS benchmark
(A. Janot, M. Gautier, M. Brunot, *Data set and reference models of EMPS*, Nonlinear System Identification
Benchmarks workshop 2019; https://www.nonlinearbenchmark.org/benchmarks/emps) from `$IDAPBC_SHARED/data/emps`,
by default `../shared/data/emps` beside the checkout; `python tools/fetch_emps.py` puts it there (`docs/data.md`
has its source and terms). Run it: `pip install ".[notebooks]" && jupyter lab notebooks/` from the checkout.""",
    ),
    (
        "code",
        """%matplotlib inline
import os
import jax
jax.config.update("jax_enable_x64", True)
import jax.numpy as jnp
import numpy as np
from IPython.display import display
import idapbc_jax as ij
import identification as idn

FAST = bool(os.environ.get("IDAPBC_NOTEBOOK_FAST"))
DURATION, ITERS, GN = (4.0, 30, 10) if FAST else (16.0, 60, 40)  # the full log: the CLI's caps
truth = ij.Dahl(sigma0=2000.0, fc=0.6, fv=0.2)
exp = ij.Experiment(substeps=10, noise_arm=0.5 * 2 * np.pi / 655360, noise_pendulum=2e-4)
t, u = idn.excitation_profile(DURATION, exp.sample_period, truth.fc)
_, qm = jax.jit(ij.rollout_open_loop)(ij.System(friction=truth), exp, jnp.zeros(5), jnp.asarray(u), jax.random.PRNGKey(0))
import tempfile
path = os.path.join(tempfile.mkdtemp(), "twin_log.csv")
idn.save_log_csv(path, t, np.asarray(qm), u)   # what a data logger on the rig would write
log = idn.load_log(path, joints=2)""",
    ),
    (
        "code",
        """res = idn.fit(log, idn.FurutaModel(), ("sigma0", "fc", "fv"),
              settings=idn.FitSettings(window=0.5, substeps=5, max_iter=ITERS, gn_iter=GN), progress=lambda m: None)
for k in res.names:
    print(f"{k:>7}: {res.values[k]:.5g} ± {res.std[k]:.2g}   (truth {getattr(truth, k):.5g})")
print("warnings:", res.warnings)
# the headline: fc and fv within 1 % (3 % on the suite's 4 s log) and within 3 standard errors of the
# truth; sigma0 within 10 % on the full log, while on the short log's few reversals it is covered by its
# 3 standard errors or the fit says that the log cannot show it
for k, tol in (("fc", 0.03 if FAST else 0.01), ("fv", 0.03 if FAST else 0.01)) + ((("sigma0", 0.10),) if not FAST else ()):
    err = abs(res.values[k] - getattr(truth, k))
    assert err < tol * getattr(truth, k) and err < 3 * res.std[k], k
flagged = any(w.startswith("sigma0 is practically unidentifiable") for w in res.warnings)
assert not FAST or flagged or abs(res.values["sigma0"] - truth.sigma0) < 3 * res.std["sigma0"]""",
    ),
    (
        "code",
        """figs = idn.plot_fit(res)  # positions, residuals, friction_hysteresis, loss_history
display(figs["positions"], figs["friction_hysteresis"])""",
    ),
    ("md", "## The EMPS benchmark (real data)"),
    (
        "code",
        """SHARED = os.environ.get("IDAPBC_SHARED", os.path.join("..", "..", "shared"))  # beside the checkout
emps = idn.load_log(os.path.join(SHARED, "data", "emps", "DATA_EMPS.mat"))
ref = {"inertia": 95.1089, "fc": 20.3935, "fv": 203.5034, "offset": -3.1648}  # the benchmark's published values
if FAST:  # the EMPS fit itself is covered by the test suite; here only its linear starting estimate
    start = idn.initial_guess(emps)
    print("initial (inverse-model least squares):", start)
    assert all(abs(start.values[k] / v - 1) < 0.03 for k, v in ref.items())
else:  # the benchmark protocol's own criterion: the whole log's free run from a state fitted on its first samples
    r = idn.fit(emps, idn.JointModel(), ("inertia", "fc", "fv", "offset", "sigma0"),
                settings=idn.FitSettings(window=1.0, substeps=1, objective="simulation"), progress=lambda m: None)
    for k in r.names:
        print(f"{k:>8}: {r.values[k]:.5g} ± {r.std[k]:.2g}" + (f"   (reference {ref[k]})" if k in ref else ""))
    print(f"free-run RMSE on DATA_EMPS: {1e3 * r.training_free_run['rmse']:.3f} mm")
    print("warnings:", r.warnings)
    # the free run follows DATA_EMPS to under 3.1 mm; J within 5 % of the reference and the offset within 0.5 N.
    # fc and fv trade against each other along this log: the free-run minimum has fc about 16 % above the
    # reference and fv 15 % below it (the reference minimises the inverse model's force error, not the free run)
    assert r.training_free_run["rmse"] < 3.1e-3
    assert abs(r.values["inertia"] / ref["inertia"] - 1) < 0.05 and abs(r.values["offset"] - ref["offset"]) < 0.5""",
    ),
]

DOA = [
    (
        "md",
        """# The domain of attraction by massive rollouts

From which states does the controller really recover? The paper certifies the sublevel set
L_V(c*) = {Hd_total < c*} (eq. 18): the largest one that is bounded and lies where Md ≻ 0. Here we compute c*
from the parameters, then classify starts on a grid by rollouts:

* **continuous, no saturation**: the setting of the proof (every start inside L_V(c*) must converge);
* **continuous, saturated at 4 N·m**: what the motor's limit does;
* **sampled**: the twin of the rig (2.5 ms sampling, encoders, backward differences, saturation).

A start has converged if it is within 3° and 0.5 rad/s of the equilibrium at the end and stayed there over the
last second; the settling time is when it entered for good.

**Data:** none measured; every trajectory here is simulated by the package (the paper's Table I rig and friction unless stated). Run it: `pip install ".[notebooks]" && jupyter lab notebooks/` from the checkout.""",
    ),
    (
        "code",
        """%matplotlib inline
import math, os
import jax
jax.config.update("jax_enable_x64", True)
jax.config.update("jax_num_cpu_devices", len(os.sched_getaffinity(0)))  # one JAX device per core
import numpy as np
from IPython.display import display
from matplotlib.figure import Figure
import idapbc_jax as ij
from idapbc_jax import certificate
from idapbc_jax.doa import GridStarts, domain_of_attraction, fraction_text

FAST = bool(os.environ.get("IDAPBC_NOTEBOOK_FAST"))  # the test suite runs a coarse grid
N_Q2, N_DQ2, DURATION = (9, 7, 6.0) if FAST else (41, 41, 10.0)
system, exp = ij.System(), ij.Experiment()
print(jax.device_count(), "devices;", N_Q2 * N_DQ2, "starts per sweep,", DURATION, "s each")""",
    ),
    ("md", "## The Lyapunov estimate, computed"),
    (
        "code",
        """est = ij.lyapunov_estimate(system, exp)
print(f"c* = {est.level:.5f} J  (limited by: {est.limited_by})")
print("q2 extent of L_V(c*) [deg]:", np.round(np.degrees(est.q2_interval), 2))
print("Md > 0 on q2 [deg]:        ", np.round(np.degrees(est.md_interval), 2))
q2 = np.linspace(np.pi - 0.9, np.pi + 0.9, 721)
m = np.asarray(certificate.min_potential_over_arm(system, exp, q2))
fig = Figure(figsize=(7, 3.2), layout="tight"); ax = fig.add_subplot()
ax.plot(np.degrees(q2), m, label="m(q2) = min over q1 of Vd")
ax.axhline(est.level, color="k", ls="--", label="c*")
for v in est.md_interval:
    ax.axvline(math.degrees(v), color="tab:red", ls=":")
ax.set_xlabel("q2 [deg]"); ax.set_ylabel("[J]"); ax.legend(); ax.grid(alpha=0.3)
display(fig)""",
    ),
    ("md", "## Three sweeps over q2 × q̇2 (q1 = qd1, arm at rest, z = 0)"),
    (
        "code",
        """grid = GridStarts({"q2": (math.radians(140), math.radians(220), N_Q2), "dq2": (-6.0, 6.0, N_DQ2)})
cases = {
    "continuous, no saturation": ("continuous", exp.replace(saturate=False)),
    "continuous, saturated": ("continuous", exp),
    "sampled (the rig)": ("sampled", exp),
}
results = {}
for name, (mode, e) in cases.items():
    study = domain_of_attraction(system, e, grid, duration=DURATION, mode=mode)
    results[name] = study
    summ = study.summary
    print(f"{name:28s}: {fraction_text(summ)} converged, "
          f"{summ['converged_in_lyapunov_estimate']}/{summ['starts_in_lyapunov_estimate']} inside L_V converged, "
          f"{summ['converged_outside_lyapunov_estimate']} converged outside it, {summ['starts_per_second']:.0f} starts/s")
    # the headline, checked whenever the notebook runs: every start inside L_V(c*) converges
    assert summ["converged_in_lyapunov_estimate"] == summ["starts_in_lyapunov_estimate"] > 0, name""",
    ),
    (
        "code",
        """for name, study in results.items():
    print(name)
    display(study.figures()["doa_q2_dq2"])""",
    ),
    (
        "md",
        """## How far beyond L_V(c*) does each loop recover?

Along the line at rest (q̇2 = 0) and at q2 = 180° (varying q̇2): the widest interval around the equilibrium
whose starts all converge, against the extent of L_V(c*) on the same line.""",
    ),
    (
        "code",
        """def recovered(values, ok, centre):
    i = int(np.argmin(np.abs(values - centre)))
    if not ok[i]:
        return (np.nan, np.nan)
    lo = hi = i
    while lo > 0 and ok[lo - 1]:
        lo -= 1
    while hi < len(ok) - 1 and ok[hi + 1]:
        hi += 1
    return values[lo], values[hi]

axes = grid.axes(exp)
q2_axis, dq2_axis = axes["q2"], axes["dq2"]
rows = []
for name, study in results.items():
    summ = study.summary
    conv = study.result.converged.reshape(grid.shape)
    lyap = study.in_lyapunov.reshape(grid.shape)
    j0, i0 = N_DQ2 // 2, N_Q2 // 2
    a = np.degrees(recovered(q2_axis, conv[:, j0], math.pi))
    b = recovered(dq2_axis, conv[i0, :], 0.0)
    la = np.degrees(recovered(q2_axis, lyap[:, j0], math.pi))
    lb = recovered(dq2_axis, lyap[i0, :], 0.0)
    rows.append((name, a, la, b, lb, summ["fraction_converged"]))
    print(f"{name:28s} at rest: q2 in [{a[0]:.1f}, {a[1]:.1f}] deg (L_V: [{la[0]:.1f}, {la[1]:.1f}]); "
          f"upright: dq2 in [{b[0]:.2f}, {b[1]:.2f}] rad/s (L_V: [{lb[0]:.2f}, {lb[1]:.2f}]); "
          f"box {100 * summ['fraction_converged']:.1f} %")""",
    ),
    (
        "md",
        """## float32: how much does it change the classification?

The same sampled sweep in float32 (about 1.7× the throughput on this CPU): the fraction of starts classified
differently, and where they lie. (Every sweep here runs the measured sweep default, the exponential midpoint rule
with 3 sub-steps per sample, and marks the boundary starts whose verdict one encoder count or another integrator
flips as uncertain: see the domain-of-attraction guide, `docs/guides/doa.md`.)""",
    ),
    (
        "code",
        """import jax.numpy as jnp
r64 = results["sampled (the rig)"].result
study32 = domain_of_attraction(system, exp, grid, duration=DURATION, mode="sampled", dtype=jnp.float32)
r32, s32 = study32.result, study32.summary
diff = r32.converged != r64.converged
both = r32.converged & r64.converged
print(f"float32 {s32['starts_per_second']:.0f} starts/s vs float64 {results['sampled (the rig)'].summary['starts_per_second']:.0f}")
print(f"classified differently: {diff.sum()} of {diff.size} ({100 * diff.mean():.2f} %)")
print(f"settling time |difference|: median {np.median(np.abs(r32.settling_time[both] - r64.settling_time[both])):.3f} s")
in_l = results["sampled (the rig)"].in_lyapunov
print(f"differences inside L_V(c*): {int((diff & in_l).sum())}")
assert int((diff & in_l).sum()) == 0 and diff.mean() < 0.05  # float32 never flips a certified start""",
    ),
]

NOTEBOOKS = {
    "01_reproduce_paper.ipynb": REPRODUCE,
    "02_identify_dahl.ipynb": IDENTIFY,
    "03_tune_gains.ipynb": TUNE,
    "04_domain_of_attraction.ipynb": DOA,
}


def build(cells):
    nb = nbformat.v4.new_notebook()
    nb.metadata["kernelspec"] = {"name": "python3", "display_name": "Python 3", "language": "python"}
    nb.cells = [nbformat.v4.new_markdown_cell(s) if k == "md" else nbformat.v4.new_code_cell(s) for k, s in cells]
    return nb


def main(argv):
    sel = argv[1:] or [""]
    for name, cells in NOTEBOOKS.items():
        if not any(s in name for s in sel):
            continue
        nb = build(cells)
        NotebookClient(nb, timeout=1800, kernel_name="python3", resources={"metadata": {"path": str(NB)}}).execute()
        nbformat.write(nb, NB / name)
        print("wrote", NB / name)


if __name__ == "__main__":
    main(sys.argv)
