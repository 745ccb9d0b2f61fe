"""The multi-start phase (estimation.multistart) on a problem with several basins.

y = e^(−t)·sin(2π f t) + a·t on t ∈ [0, 1], f = "Battery.tau_1" in [0.5, 8] Hz, a = "Battery.A_0":
the cost in f has a local minimum near every period that matches part of the wave, so a local
fit from f = 6 Hz ends near 6.2 Hz, ~4000× the noise cost above the truth (f = 3, a = 1),
while the global minimum is the only one with the noise's cost (400 samples, σ = 0.01:
SSR ≈ 0.04).  The Battery names are only labels for the curve's two parameters.
"""

from __future__ import annotations

import json
import re
import subprocess
import sys
import threading
from concurrent.futures import ThreadPoolExecutor
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
from curve_problem import CurveProblem

from estimation import multistart
from estimation.multistart import MultiStart, search
from estimation.optimiser import fit
from estimation.space import FreeParameter, ParameterSpace

SIGMA = 0.01


class _Wave(CurveProblem):
    arguments = ("A_0", "tau_1")

    def __init__(self, space: ParameterSpace) -> None:
        self.space = space
        self.t = np.linspace(0.0, 1.0, 400)
        noise = SIGMA * np.random.default_rng(0).standard_normal(self.t.size)
        self.y = self.model(1.0, 3.0) + noise

    def model(self, a: float, f: float) -> np.ndarray:
        return np.exp(-self.t) * np.sin(2 * np.pi * f * self.t) + a * self.t


@pytest.fixture()
def wave() -> _Wave:
    free = [
        FreeParameter("Battery", "A_0", -2.0, 2.0, False),
        FreeParameter("Battery", "tau_1", 0.5, 8.0, False),
    ]
    return _Wave(ParameterSpace(free, {"Battery": {"A_0": 0.5, "tau_1": 6.0}}))


def test_a_local_fit_stays_in_the_wrong_basin_and_multistart_finds_the_global_one(wave):
    local = fit(wave, max_nfev=50)
    assert abs(local.values["Battery.tau_1"] - 3.0) > 2.0
    assert local.ssr > 1000 * 400 * SIGMA**2  # a minimum, but far above the noise
    found = fit(wave, max_nfev=50, multistart=MultiStart(starts=16, seed=0))
    assert found.values["Battery.tau_1"] == pytest.approx(3.0, abs=3 * found.std[1])
    assert found.values["Battery.A_0"] == pytest.approx(1.0, abs=3 * found.std[0])
    assert found.ssr == pytest.approx(400 * SIGMA**2, rel=0.2)
    phase = found.global_phase
    assert phase["stopped"] == "hits" and phase["hits"] >= 2
    assert not phase["possibly_not_global"]
    # every start's record is there, the user's first; its short fit did not reach the best
    assert [r["index"] for r in phase["runs"]] == list(range(phase["starts"]))
    assert phase["runs"][0]["origin"] == "start"
    assert phase["runs"][0]["cost"] > phase["best_cost"] + phase["tolerance_cost"]
    # the tolerance is the equal-cost one: ½χ²_{2,0.95}·s², s² = SSR/(N − p)
    assert phase["tolerance_cost"] == pytest.approx(5.991 * phase["best_cost"] / 398, rel=1e-3)
    json.dumps(found.to_dict()["global_phase"])  # estimates.json takes it as it is


def test_a_short_fit_ends_where_scipys_does_without_simulating_its_last_jacobian(wave):
    """A start's short fit that is not refined ends at the point and cost of scipy's own
    least_squares with every Jacobian, but the Jacobian scipy asks for after the budget's
    last evaluation (which no step uses) is not simulated: p simulations less per start."""
    from scipy.optimize import least_squares

    from estimation.optimiser import FD_STEP, Evaluator

    simulated: list[bytes] = []
    evaluate = wave.evaluate

    def counted(u):
        simulated.append(np.ascontiguousarray(u, float).tobytes())
        return evaluate(u)

    wave.evaluate = counted
    settings = MultiStart(starts=16, seed=0)
    phase = fit(wave, max_nfev=50, multistart=settings).global_phase
    wave.evaluate = evaluate
    lo, hi = wave.space.bounds
    short = [r for r in phase["runs"] if not r["refined"]]
    assert len(short) >= 6
    for run in short:
        ev = Evaluator(wave)
        ref = least_squares(
            lambda u, ev=ev: ev.one(u).r,
            np.array(run["u_start"]),
            jac=lambda u, ev=ev: ev.jacobian(u, lo, hi, FD_STEP),
            bounds=(lo, hi),
            method="trf",
            x_scale=1.0,
            max_nfev=settings.short_nfev,
            ftol=1e-8,
            xtol=1e-8,
            gtol=1e-10,
        )
        assert run["u_end"] == ref.x.tolist() and run["cost"] == float(ref.cost)
        end = np.array(run["u_end"])
        columns = [end + np.where(end + FD_STEP <= hi, FD_STEP, -FD_STEP) * e for e in np.eye(2)]
        # (on this wave every short fit's last step is accepted, so scipy asks for them)
        assert not {c.tobytes() for c in columns} & set(simulated)
    assert len(simulated) == len(set(simulated))  # nothing simulated twice


def _counting(wave: _Wave, fail_after: int | None = None):
    """A LocalFit on the wave (least_squares through ``fit``'s own path is not needed to test
    the bookkeeping: scipy's on the analytic residual) that counts calls and can be made to
    stop like a killed run after ``fail_after`` of them."""
    from scipy.optimize import least_squares

    calls = []

    def local(u, nfev, target=None):
        if fail_after is not None and len(calls) >= fail_after:
            raise KeyboardInterrupt
        calls.append(u.copy())
        lo, hi = wave.space.bounds
        res = least_squares(lambda v: wave.evaluate(v).r, u, bounds=(lo, hi), max_nfev=nfev)
        return res.x, float(res.cost), int(res.nfev)

    return local, calls


def _search(wave, local, settings, ledger=None):
    lo, hi = wave.space.bounds
    return search(local, wave.space.x0(), lo, hi, settings, wave.y.size, 50, ledger=ledger)


def test_stop_rule_k_hits(wave):
    local, calls = _counting(wave)
    for k in (2, 3):
        calls.clear()
        _, info = _search(wave, local, MultiStart(starts=64, batch=4, hits=k, refine=2))
        assert info["stopped"] == "hits" and info["hits"] >= k
        # it stopped at the first batch that had k hits: the batch before had fewer
        costs = [r["cost"] for r in info["runs"][:-4]]
        best, tol = info["best_cost"], info["tolerance_cost"]
        earlier = [r for r in info["runs"][:-4] if r["cost"] <= best + tol]
        assert len(earlier) < k or not costs
        assert len(calls) == info["starts"] + sum(r["refined"] for r in info["runs"])


def test_start_and_time_budget(wave):
    local, _ = _counting(wave)
    # hits that cannot be reached: the start budget ends it, and says so
    _, info = _search(wave, local, MultiStart(starts=6, batch=4, hits=50))
    assert (info["stopped"], info["starts"]) == ("start budget", 6)
    _, info = _search(wave, local, MultiStart(starts=64, batch=4, hits=50, budget_s=1e-9))
    assert (info["stopped"], info["starts"]) == ("time budget", 4)
    # one start that reaches the best alone is flagged
    _, info = _search(wave, local, MultiStart(starts=2, batch=2, hits=2, refine=1))
    if info["hits"] < 2:
        assert info["possibly_not_global"]


def test_resume_skips_finished_starts_and_ends_the_same(wave, tmp_path):
    settings = MultiStart(starts=24, batch=4, hits=3, refine=2, seed=3)
    local, calls = _counting(wave)
    u_ref, ref = _search(wave, local, settings)
    total = len(calls)
    assert total > 8  # several batches, so that the interruption falls mid-phase
    ledger = tmp_path / "fit.starts"
    stopped, _ = _counting(wave, fail_after=total - 3)
    with pytest.raises(KeyboardInterrupt):
        _search(wave, stopped, settings, ledger)
    resumed, calls = _counting(wave)
    u, info = _search(wave, resumed, settings, ledger)
    assert len(calls) == 3  # only the fits the interruption stopped
    assert info["resumed_runs"] == total - 3
    np.testing.assert_array_equal(u, u_ref)
    assert [r["cost"] for r in info["runs"]] == [r["cost"] for r in ref["runs"]]
    # a record cut short by a kill is ignored, the complete ones kept
    ledger.write_bytes(ledger.read_bytes()[:-7])
    assert multistart.Ledger(ledger).resumed == total - 1


def test_design_is_seeded_space_filling_within_the_bounds(wave):
    lo, hi = wave.space.bounds
    a = multistart.design(MultiStart(seed=1), lo, hi, 16)
    b = multistart.design(MultiStart(seed=1), lo, hi, 16)
    c = multistart.design(MultiStart(seed=2), lo, hi, 16)
    np.testing.assert_array_equal(a, b)
    assert not np.array_equal(a, c)
    assert np.all((a >= lo) & (a <= hi))
    # space-filling: every quarter of each axis holds 4 of the 16 points (Sobol balance)
    quarter = np.floor(4 * (a - lo) / (hi - lo)).astype(int)
    for j in range(a.shape[1]):
        assert np.bincount(quarter[:, j], minlength=4).tolist() == [4, 4, 4, 4]


@pytest.mark.parametrize(
    ("option", "value", "message"),
    [
        ("--starts", "0", "--starts must be >= 1, got '0'"),
        ("--starts", "many", "--starts must be an integer, got 'many'"),
        ("--budget-s", "-5", "--budget-s must be > 0, got '-5'"),
        ("--budget-s", "nan", "--budget-s must be a finite number, got 'nan'"),
        ("--budget-s", "inf", "--budget-s must be a finite number, got 'inf'"),
    ],
)
@pytest.mark.parametrize("command", ["battery", "pipeline"])
def test_cli_refuses_bad_multistart_options(tmp_path, command, option, value, message):
    args = [sys.executable, "-m", "crank", "estimate", command, "--data", str(tmp_path)]
    args += ["--out", str(tmp_path / "out"), option, value]
    done = subprocess.run(args, capture_output=True, text=True, timeout=120)
    assert done.returncode == 2
    lines = [line for line in done.stderr.splitlines() if line.strip()]
    assert len(lines) == 1 and message in lines[0], done.stderr
    assert not (tmp_path / "out").exists()


def _phase(share: float, starts: int) -> dict:
    """A multi-start phase over the 5 battery parameters' box [0, 1]⁵ whose local fits end
    at minimum A (cost 1) from the lowest ``share`` of the first axis, else at B (cost 5);
    the start values lie at 0, in A's basin."""
    lo, hi = np.zeros(5), np.ones(5)

    def local(u, nfev, target=None):
        a = u[0] < share or u[0] == 0.25  # a refinement stays where its short fit ended
        return np.full(5, 0.25 if a else 0.75), 1.0 if a else 5.0, nfev

    return search(local, lo, lo, hi, MultiStart(starts=starts, batch=4), 1000, 10)[1]


def test_report_shows_waterfall_end_points_and_the_possibly_not_global_fit(tmp_path):
    from estimates_fixture import battery_folder

    from estimation.report import write_report

    folder = tmp_path / "battery"
    est = battery_folder(folder)
    phases = [_phase(0.5, 16), _phase(1e-9, 8)]  # A reached by several starts / by one
    assert phases[0]["stopped"] == "hits" and phases[0]["hits"] >= 2
    assert (phases[1]["stopped"], phases[1]["hits"]) == ("start at its minimum", 1)
    fitted = [r for r in est["records"] if r["role"] == "estimation" and r["status"] == "ok"]
    for r, phase in zip(fitted, phases, strict=False):
        r["global_phase"] = phase
    (folder / "estimates.json").write_text(json.dumps(est))
    page = write_report(folder).read_text()
    section = page[page.index("<h3>Multi-start</h3>") :]
    rows = re.findall(r"<tr><td>(crank[^<]*)</td><td>(\d+)</td><td>(\d+)</td><td>([^<]*)</td>",
                      section)  # fmt: skip
    names = [Path(r["file"]).name for r in fitted[:2]]
    expected = [
        (n, str(p["starts"]), str(p["hits"]), p["stopped"])
        for n, p in zip(names, phases, strict=True)
    ]
    assert sorted(rows) == sorted(expected)
    assert section.count("possibly not global") >= 2  # the explanation and the one record
    assert "<td>joint fit</td>" not in section  # no joint fit, no joint row


def test_report_shows_the_joint_fits_multistart_beside_the_records(tmp_path):
    """The joint fit's phase (over the joint cost) is a row of the table and a panel of the
    waterfall, annotated with the candidate it started from."""
    from estimates_fixture import battery_folder

    from estimation import figures
    from estimation.report import write_report

    folder = tmp_path / "battery"
    est = battery_folder(folder)
    fitted = [r for r in est["records"] if r["role"] == "estimation" and r["status"] == "ok"]
    fitted[0]["global_phase"] = _phase(0.5, 16)
    joint = _phase(1e-9, 8)
    est["joint"] = {"status": "ok", "started_from": "GLS", "global_phase": joint}
    assert [Path(r["file"]).name for r in figures.multistart_fits(est)] == [
        Path(fitted[0]["file"]).name,
        "joint fit",
    ]
    (folder / "estimates.json").write_text(json.dumps(est))
    page = write_report(folder).read_text()
    section = page[page.index("<h3>Multi-start</h3>") :]
    row = f"<tr><td>joint fit</td><td>{joint['starts']}</td><td>{joint['hits']}</td>"
    assert row + f"<td>{joint['stopped']}</td>" in section
    assert (folder / "figures" / "multistart_waterfall.png").stat().st_size > 10_000
    for png in ("multistart_waterfall.png", "multistart_parameters.png"):
        assert (folder / "figures" / png).stat().st_size > 10_000


def test_resume_refines_what_the_uninterrupted_run_refined(tmp_path):
    """The refine choice after batch b sees only batches 1…b, also when a resumed run's
    ledger already holds the short fits of later batches: here a later batch holds the lowest
    short fit, which an unrestricted choice would refine already after the first batch."""
    lo, hi = np.zeros(3), np.ones(3)
    settings = MultiStart(starts=12, batch=4, hits=99, refine=1, short_nfev=4, seed=2)

    def local(u, nfev, target=None):  # short fit: cost Σu at the start; refine: half of it
        return u.copy(), float(u.sum()) / (2.0 if nfev > 4 else 1.0), nfev

    _, whole = search(local, hi, lo, hi, settings, 100, 50)
    short = np.array([sum(r["u_start"]) for r in whole["runs"]])  # each start's short cost
    assert int(np.argmin(short[:4])) not in np.argsort(short)[:3]  # the case (seeded design)
    calls = []

    def interrupted(u, nfev, target=None):
        if nfev > 4 and len(calls) >= 12:  # all 12 short fits done, the last refine not
            raise KeyboardInterrupt
        calls.append(nfev)
        return local(u, nfev, target)

    ledger = tmp_path / "fit.starts"
    with pytest.raises(KeyboardInterrupt):
        search(interrupted, hi, lo, hi, settings, 100, 50, ledger=ledger)
    _, resumed = search(local, hi, lo, hi, settings, 100, 50, ledger=ledger)
    assert [(r["index"], r["cost"], r["refined"]) for r in resumed["runs"]] == [
        (r["index"], r["cost"], r["refined"]) for r in whole["runs"]
    ]
    assert sum(r["refined"] for r in whole["runs"]) == 3


def test_a_later_refinement_stops_where_it_reaches_the_best(wave, monkeypatch):
    """After the first refinement has converged, a batch's other refinements run only until
    they reach its cost within the tolerance (all the stop rule asks), not to convergence:
    the same hits and best point, fewer simulations than refining both to convergence."""
    settings = MultiStart(starts=16, seed=0)
    found = fit(wave, max_nfev=50, multistart=settings)
    phase = found.global_phase
    refined = [r for r in phase["runs"] if r["refined"]]
    first, *later = sorted(refined, key=lambda r: r["nfev"] if r["at_hit"] else -1)
    assert not first["at_hit"] and later and all(r["at_hit"] for r in later)
    for r in later:
        assert r["cost"] <= phase["best_cost"] + phase["tolerance_cost"]
    assert phase["stopped"] == "hits" and phase["hits"] >= 2
    # the same fit with every refinement run to convergence (the targets dropped) reaches
    # the same best cost within the tolerance, with more simulations
    from estimation import optimiser

    def to_convergence(local, *args, **kwargs):
        return search(lambda u, nfev, target: local(u, nfev, None), *args, **kwargs)

    monkeypatch.setattr(optimiser, "search", to_convergence)
    plain = fit(wave, max_nfev=50, multistart=settings)
    assert phase["nfev"] < plain.global_phase["nfev"]
    assert found.ssr == pytest.approx(plain.ssr, abs=2 * phase["tolerance_cost"])


def test_the_search_stops_when_the_users_start_sits_at_the_best_minimum():
    """The user's start whose short fit already ends within the tolerance of the best cost,
    which is its own refinement's and which no other start reached: one batch, stopped by
    "start at its minimum" and flagged possibly not global; a start whose short fit was
    still above its minimum goes on to the start budget."""
    lo, hi = np.zeros(5), np.ones(5)

    def at_minimum(u, nfev, target=None):  # the start (0) is at A; every other start ends at B
        a = bool(np.all(u == 0) or np.all(u == 0.25))
        return np.full(5, 0.25 if a else 0.75), 1.0 if a else 5.0, nfev

    _, info = search(at_minimum, lo, lo, hi, MultiStart(starts=16, batch=4), 1000, 10)
    assert (info["stopped"], info["starts"], info["hits"]) == ("start at its minimum", 4, 1)
    assert info["possibly_not_global"] and info["best_start"] == 0
    every = MultiStart(starts=16, batch=4, start_minimum_stops=False)  # every start must run
    _, info = search(at_minimum, lo, lo, hi, every, 1000, 10)
    assert (info["stopped"], info["starts"]) == ("start budget", 16)

    def above(u, nfev, target=None):  # as above, but the start's short fit ends at cost 2
        if np.all(u == 0):
            return np.full(5, 0.25), 2.0, nfev
        return at_minimum(u, nfev)

    _, info = search(above, lo, lo, hi, MultiStart(starts=16, batch=4), 1000, 10)
    assert (info["stopped"], info["starts"], info["hits"]) == ("start budget", 16, 1)


def test_a_resumed_search_judges_each_batch_by_the_refinements_made_so_far(tmp_path):
    """A ledger holds the refinements of later batches too; the verdict after a batch must
    not count them (here the start is refined only in batch 2, where it reaches the best: a
    resume that counted it after batch 1 would stop there, with 4 starts instead of 8)."""
    lo, hi = np.zeros(3), np.ones(3)
    settings = MultiStart(starts=8, batch=4, hits=2, refine=1, short_nfev=4, seed=2)
    points = [lo, *multistart.design(settings, lo, hi, 7)]
    short_cost = [2.0, 1.0, 5.0, 5.0, 9.0, 9.0, 9.0, 9.0]

    def local(u, nfev, target=None):
        i = next(k for k, p in enumerate(points) if np.array_equal(p, u))
        if nfev == 4:
            return u.copy(), short_cost[i], nfev
        return u.copy(), 0.5 if i in (0, 1) else short_cost[i] / 2, nfev

    ledger = tmp_path / "fit.starts"
    _, whole = search(local, lo, lo, hi, settings, 1000, 50, ledger=ledger)
    assert (whole["stopped"], whole["starts"]) == ("hits", 8)
    _, again = search(local, lo, lo, hi, settings, 1000, 50, ledger=ledger)
    assert (again["stopped"], again["starts"], again["resumed_runs"]) == ("hits", 8, 10)


@pytest.mark.parametrize("cut", [1.2, 0.9])
def test_the_refinements_cut_by_their_budget_are_continued_before_the_best_is_chosen(tmp_path, cut):
    """A refinement ends at the fit's ``max_nfev``, not at a minimum (a Model 1 cranking
    record from the thesis start: the lowest cut refinement's basin lay 203 s² above the
    truth's, the second's reached it).  Here start A's refinement converges at cost 1.0 and
    the user's start's is cut at ``cut`` on its way to 0.5 (at 0.9 it is below A's, so it
    stops "at a hit" of A's cost although still descending): the search, ended by its start
    budget with the best reached once, continues both and chooses the user's start's
    minimum; with ``finish`` 0 it keeps the lower cut point.  A rerun on the ledger
    simulates nothing."""
    lo, hi = np.zeros(1), np.ones(1)
    settings = MultiStart(starts=4, batch=4, hits=2, refine=2, short_nfev=4, seed=2)
    a = multistart.design(settings, lo, hi, 3)[0]  # the first Sobol start: basin A
    calls = []

    def local(u, nfev, target=None):
        calls.append(nfev)
        in_a = np.array_equal(u, a) or np.array_equal(u, [0.25])
        if nfev == 4:  # short fits stay where they start: A lowest, the user's start next
            return u.copy(), 1.0 if in_a else 2.0 if np.array_equal(u, [0.8]) else 3.0, nfev
        if in_a:
            return np.array([0.25]), 1.0, nfev  # converged
        if np.array_equal(u, [0.9]) or np.array_equal(u, [0.75]):
            return np.array([0.75]), 0.5, nfev  # continued: its minimum
        return np.array([0.9]), cut, nfev  # cut by the budget, still descending

    start = np.array([0.8])
    ledger = tmp_path / "fit.starts"
    u, info = search(local, start, lo, hi, settings, 1000, 10, ledger=ledger)
    np.testing.assert_array_equal(u, [0.75])
    assert (info["best_start"], info["best_cost"]) == (0, 0.5)
    assert info["stopped"] == "start budget" and sorted(info["finished"]) == [0, 1]
    assert [r["finished"] for r in info["runs"]] == [True, True, False, False]
    calls.clear()
    again_u, again = search(local, start, lo, hi, settings, 1000, 10, ledger=ledger)
    assert calls == [] and again["runs"] == info["runs"]
    np.testing.assert_array_equal(again_u, u)
    # without the continuation the search keeps the lower cut point
    u, info = search(local, start, lo, hi, replace(settings, finish=0), 1000, 10)
    np.testing.assert_array_equal(u, [0.25] if cut > 1.0 else [0.9])
    assert info["finished"] == [] and info["best_cost"] == min(cut, 1.0)


class _DampedWave(_Wave):
    """The wave at another operating point: its own damping and drift, the same f and a."""

    def __init__(self, space: ParameterSpace, damping: float, seed: int) -> None:
        self.space, self.damping = space, damping
        self.t = np.linspace(0.0, 1.0, 400)
        noise = SIGMA * np.random.default_rng(seed).standard_normal(self.t.size)
        self.y = self.model(1.0, 3.0) + noise

    def model(self, a: float, f: float) -> np.ndarray:
        return np.exp(-self.damping * self.t) * np.sin(2 * np.pi * f * self.t) + a * self.t**2


def test_the_joint_fit_searches_the_joint_cost_from_sobol_starts_too(wave, tmp_path):
    """Issue 21, item 4: the joint fit's global phase runs over the joint cost.  Two records
    of one wave at two operating points, each fitted locally from f = 6 Hz (as a record's fit
    ends when its own phase misses the basin): both end in the wrong basin, and so do the
    joint fits from every candidate (the records' end points, the start values) — the fits
    the old code ran.  The joint multi-start's Sobol starts find the two records' common
    minimum at the noise's cost, its refined fits are the equal-cost check's minima, and its
    waterfall is in the entry."""
    from estimation import joint_fit, progress, stage_inputs
    from estimation.joint import JointResiduals

    space = wave.space
    parts = [_DampedWave(space, 1.0, 1), _DampedWave(space, 2.5, 2)]
    own = [fit(p, max_nfev=50) for p in parts]
    for res in own:
        assert abs(res.values["Battery.tau_1"] - 3.0) > 1.5  # missed: a wrong basin
        assert res.ssr > 1000 * 400 * SIGMA**2
    candidates = {"start values": space.x0(), **{f"r{k}": r.u for k, r in enumerate(own)}}

    class _Rec:
        file = tmp_path / "r.csv"

    def joint(stage: str, folder: Path) -> dict:
        folder.mkdir(exist_ok=True)
        options = stage_inputs.StageOptions(stage=stage, max_nfev=50)
        residuals = JointResiduals(parts, space)
        reporter = progress.Reporter("test", 1)
        return joint_fit.joint_fit(
            residuals, [_Rec(), _Rec()], candidates, options, folder, None, reporter
        )

    # the battery stage's joint fit keeps the refits from the candidates (cost), and misses
    old = joint("battery", tmp_path / "battery")
    assert not old["global_phase"] and abs(old["parameters"]["Battery.tau_1"]["value"] - 3) > 0.5
    entry = joint("cranking", tmp_path)
    assert entry["status"] == "ok"
    values = {n: p["value"] for n, p in entry["parameters"].items()}
    assert values["Battery.tau_1"] == pytest.approx(3.0, abs=0.05)
    assert values["Battery.A_0"] == pytest.approx(1.0, abs=0.05)
    assert entry["ssr"] == pytest.approx(800 * SIGMA**2, rel=0.2)  # the noise's cost
    phase = entry["global_phase"]
    # the best candidate by joint cost first, the other two next, then Sobol points
    assert [r["origin"] for r in phase["runs"][:3]] == [
        "start",
        *sorted(set(candidates) - {entry["started_from"]}, key=entry["start_candidates"].get),
    ]
    assert {r["origin"] for r in phase["runs"][3:]} == {"sobol"}
    assert phase["runs"][phase["best_start"]]["origin"] == "sobol"
    refined = [r for r in phase["runs"] if r["refined"] and r["index"] != phase["best_start"]]
    assert len(entry["equal_cost_minima"]["minima"]) == len(refined) >= 1
    assert (tmp_path / "joint.starts").is_file()  # its ledger: a stopped run resumes


class _Thinned(_Wave):
    """The wave on every 4th of its samples: the short fits' cheaper residuals (a battery
    record's screened samples), counting the simulations made on it."""

    def __init__(self, full: _Wave) -> None:
        self.space = full.space
        self.t, self.y = full.t[::4], full.y[::4]
        self.calls = 0

    def evaluate(self, u):
        self.calls += 1
        return super().evaluate(u)


def test_short_fits_on_thinned_samples_are_ranked_by_their_full_cost(wave, tmp_path):
    """With ``short_residuals`` the short fits descend on the thinned samples, each end point
    is simulated once on every sample and that cost ranks it: every run's cost in the ledger
    is the full residuals' at its end point, the search still finds the global basin, and a
    rerun replays both caches without a simulation."""
    thin = _Thinned(wave)
    settings = MultiStart(starts=16, seed=0, short_nfev=8)
    ckpt = tmp_path / "fit.evals"
    found = fit(wave, max_nfev=50, multistart=settings, short_residuals=thin, checkpoint=ckpt)
    assert found.values["Battery.tau_1"] == pytest.approx(3.0, abs=3 * found.std[1])
    assert found.ssr == pytest.approx(400 * SIGMA**2, rel=0.2)
    phase = found.global_phase
    for run in phase["runs"]:
        r = wave.evaluate(np.array(run["u_end"])).r
        assert run["cost"] == pytest.approx(0.5 * float(r @ r), rel=1e-12)
    shorts = [r for r in phase["runs"] if not r["refined"]]
    assert shorts and thin.calls >= len(phase["runs"])  # the short fits ran on the thin ones
    assert ckpt.with_suffix(".short").exists()
    again = _Thinned(wave)
    rerun = fit(wave, max_nfev=50, multistart=settings, short_residuals=again, checkpoint=ckpt)
    assert again.calls == 0
    np.testing.assert_array_equal(rerun.x, found.x)


class _CountingExecutor(ThreadPoolExecutor):
    """An in-process executor that records what it is given: each task's function name."""

    def __init__(self) -> None:
        super().__init__(2)
        self.tasks: list[str] = []
        self._lock = threading.Lock()

    def submit(self, fn, /, *args, **kwargs):
        with self._lock:
            self.tasks.append(fn.__name__)
        return super().submit(fn, *args, **kwargs)


@pytest.mark.parametrize("thinned", [False, True])
def test_on_an_executor_each_short_fit_is_one_task_with_the_serial_result(wave, thinned):
    """On workers a short fit runs whole as one task (``optimiser.short_fit_task``), not as
    one task per simulation (whose round trips cost the main process as much CPU as the
    workers lost: 1 → 2 workers gained 1.73×); the refinements still send their simulations
    one by one.  The result is the serial one to the last bit."""
    thin = _Thinned(wave) if thinned else None
    settings = MultiStart(starts=16, seed=0, short_nfev=8)
    serial = fit(wave, max_nfev=50, multistart=settings, short_residuals=thin)
    with _CountingExecutor() as ex:
        pooled = fit(wave, max_nfev=50, multistart=settings, short_residuals=thin, executor=ex)
    shorts = pooled.global_phase["starts"]
    assert ex.tasks.count("short_fit_task") == shorts == serial.global_phase["starts"]
    assert ex.tasks.count("_call") > 0  # the refinements' and the final fit's simulations
    np.testing.assert_array_equal(pooled.x, serial.x)
    assert pooled.ssr == serial.ssr and pooled.nfev == serial.nfev
    assert [r["cost"] for r in pooled.global_phase["runs"]] == [
        r["cost"] for r in serial.global_phase["runs"]
    ]


def test_no_refinement_is_continued_where_the_best_was_reached_more_than_once(wave):
    """Step 5 continues the cut refinements only where the best was reached once: a search
    that must run every start (``hits`` beyond the starts: a fixed amount of work) and whose
    best two or more starts reach ends as it is."""
    settings = MultiStart(starts=16, seed=0, hits=99, start_minimum_stops=False)
    phase = fit(wave, max_nfev=50, multistart=settings).global_phase
    assert phase["stopped"] == "start budget" and phase["hits"] >= 2
    assert phase["finished"] == []


@pytest.mark.parametrize(("d", "n"), [(5, 7), (14, 15), (2, 16), (3, 1), (2, 0)])
def test_sobol_points_are_scipys_first_n_without_a_warning(d, n):
    """``sobol_points`` draws a power of 2 and cuts: the same points as ``Sobol.random(n)``,
    and no "balance properties" warning, which a ``catch_warnings`` in threads let through
    to the user as a ``crank estimate: warning:`` line."""
    import warnings

    from scipy.stats import qmc

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        reference = qmc.Sobol(d=d, scramble=True, seed=3).random(n)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        points = multistart.sobol_points(d, n, seed=3)
    np.testing.assert_array_equal(points, reference)
