"""Evaluation: regimes, the operator on exactly the regime's sensors, Suite 1 / Suite 2 end to end through the CLI with
resume after an interruption, the report from fixture records, and the CLI's errors."""

import json
from dataclasses import replace
from types import SimpleNamespace

import cv2
import numpy as np
import pytest
import torch
from conftest import PRESS  # the press_bench fixture's segments

from egr_ms import layout
from egr_ms.analysis import report, stats, tables
from egr_ms.demos.benchmark import load_benchmark
from egr_ms.demos.dataset import STATE_DIM
from egr_ms.eval import cli, regimes
from egr_ms.eval.policies import float_views, predict_rows, untrained_checkpoint
from egr_ms.eval.results import read_jsonl
from egr_ms.policy.config import PolicyConfig
from egr_ms.policy.runner import PolicyRunner

TINY = PolicyConfig(chunk=8, width=32, expert_width=16, depth=2, n_heads=2, head_dim=16, stem_channels=8)
SEGMENTS = load_benchmark()


pytestmark = pytest.mark.usefixtures("one_thread")  # conftest.py


@pytest.fixture(scope="module")
def ckpt(tmp_path_factory):
    path = tmp_path_factory.mktemp("ckpt") / "policy.pt"
    # perturbed weights: a fresh policy's zero-started modulations make it ignore its observations
    return untrained_checkpoint(path, [s.instruction for s in SEGMENTS], method="egr", policy_config=TINY,
                                perturb=0.05, seed=3)


def _one_of_each_kind():
    return {k: [s for s in SEGMENTS if s.kind == k][:3] for k in ("NAV", "MAN", "touch")}


# ------------------------------------------------------------------ regimes
def test_each_regime_corrupts_exactly_its_sensors():
    for kind, segs in _one_of_each_kind().items():
        assert segs, f"no {kind} segment in the shipped benchmark"
        for seg in segs:
            assert list(seg.regimes) == list(regimes.regime_names(kind))
            masks = {r: regimes.regime_mask(seg, r) for r in seg.regimes}
            named = {r: {s for s, m in zip(layout.SENSORS, masks[r].tolist(), strict=True) if m} for r in masks}
            assert named["Clean"] == set()
            if kind == "MAN":
                assert named["NoUseless"] == set(seg.useless) and "head" not in named["NoUseless"]
                kept = set(layout.SENSORS) - named["UsefulOnly"]
                assert len(kept) == 1 and kept <= set(seg.useful)  # the single useful sensor kept
                assert kept == {max(seg.useful, key=lambda s: seg.mean_evidence[s])}
            else:
                keep = "head" if kind == "NAV" else "tactile"
                assert named["SingleUseful"] == set(layout.SENSORS) - {keep}
            if kind == "touch":
                assert named["RealDistractor"] == set()  # physical distractors instead of the operator
                assert named["OneUseless"] == {f"{seg.arm}_wrist"} and named["OneUseless"] <= set(seg.useless)
            other = next(r for r in regimes.regime_names() if r not in seg.regimes)
            with pytest.raises(ValueError, match=f"does not apply to {kind} segment"):
                regimes.regime_mask(seg, other)


def test_the_registry_picks_the_sensors_curation_stored_on_every_shipped_segment():
    # the built-ins pick from the stored labels what curation stored with them: the records cannot have changed
    assert len(SEGMENTS) > 50
    for seg in SEGMENTS:
        assert regimes.regime_sensors(seg) == seg.regimes, seg.id


def test_each_built_in_picker_follows_its_rule_on_synthetic_labels():
    def seg(kind, useful, mean_evidence=None, arm="right"):
        return SimpleNamespace(id="s", kind=kind, arm=arm, useful=useful,
                               useless=[s for s in layout.SENSORS if s not in useful],
                               mean_evidence=mean_evidence or dict.fromkeys(layout.SENSORS, 0.0))

    man = seg("MAN", ["head", "left_wrist"], {"head": 0.05, "left_wrist": 1.0, "right_wrist": 0.0, "tactile": 0.0})
    assert regimes.regime_sensors(man) == {
        "Clean": [], "NoUseless": ["right_wrist", "tactile"], "UsefulOnly": ["head", "right_wrist", "tactile"]}
    assert regimes.corrupted_sensors(seg("MAN", []), "UsefulOnly") == list(layout.SENSORS)  # none useful: all
    assert regimes.regime_sensors(seg("NAV", ["head", "right_wrist"])) == {
        "Clean": [], "SingleUseful": ["left_wrist", "right_wrist", "tactile"]}  # NAV keeps the head, not the max
    touch = seg("touch", ["tactile"])
    assert regimes.regime_sensors(touch) == {
        "Clean": [], "OneUseless": ["right_wrist"], "SingleUseful": ["head", "left_wrist", "right_wrist"],
        "RealDistractor": []}
    assert regimes.corrupted_sensors(seg("touch", ["tactile"], arm="left"), "OneUseless") == ["left_wrist"]
    with pytest.raises(ValueError, match="no single wrist camera on the None hand"):
        regimes.corrupted_sensors(seg("touch", ["tactile"], arm=None), "OneUseless")
    assert [n for n in regimes.regime_names() if regimes.get_regime(n).scene is not None] == ["RealDistractor"]
    assert regimes.panels()[:5] == [("NAV", "Clean"), ("NAV", "SingleUseful"), ("MAN", "Clean"),
                                    ("MAN", "NoUseless"), ("MAN", "UsefulOnly")]


def test_registering_a_regime_checks_what_it_declares():
    pick = lambda seg: ["head"]  # noqa: E731
    for kwargs, message in ((dict(name="all"), "is not 'all'"), (dict(name="a b"), "only letters"),
                            (dict(kinds=()), "give the segment kinds"), (dict(kinds=("NAV", "NAV")), "each once"),
                            (dict(kinds=("MANN",)), "unknown segment kind of regime 'X' 'MANN' \\(did you mean 'MAN'"),
                            (dict(corrupts="head"), "corrupts must be callable"),
                            (dict(scene=3), "scene must be callable"),
                            (dict(useless_only=True, corrupted_input=False), "useless_only regimes corrupt inputs")):
        with pytest.raises(ValueError, match=message):
            regimes.Regime(**{"name": "X", "kinds": ("NAV",), "corrupts": pick, **kwargs})
    with pytest.raises(ValueError, match="registered already"):
        regimes.register_regime(regimes.Regime("Clean", ("NAV",), pick))
    bad = regimes.register_regime(regimes.Regime("Bad", ["MAN"], lambda seg: ["nose"]))
    try:
        assert bad.kinds == ("MAN",) and regimes.regime_order(["Zed", "Bad", "Clean"]) == ["Clean", "Bad", "Zed"]
        with pytest.raises(ValueError, match=r"regime Bad names unknown sensors \['nose'\]"):
            regimes.regime_mask(next(s for s in SEGMENTS if s.kind == "MAN"), "Bad")
    finally:
        assert regimes.unregister_regime("Bad") is bad
    with pytest.raises(ValueError, match="unknown regime 'Bad'"):
        regimes.get_regime("Bad")


def test_operator_hits_exactly_the_masked_sensors_with_independent_draws():
    seg = next(s for s in SEGMENTS if s.kind == "MAN")
    mask = regimes.regime_mask(seg, "UsefulOnly")  # three of four sensors
    b = 5
    images = {s: torch.zeros(b, 3, *layout_hw) for s, layout_hw in zip(layout.SENSORS, TINY.image_sizes, strict=True)}
    out = regimes.corrupt_views(images, mask, layout.SENSORS, torch.Generator().manual_seed(0))
    again = regimes.corrupt_views(images, mask, layout.SENSORS, torch.Generator().manual_seed(0))
    other = regimes.corrupt_views(images, mask, layout.SENSORS, torch.Generator().manual_seed(1))
    erased = {}
    for s, m in zip(layout.SENSORS, mask.tolist(), strict=True):
        assert torch.equal(out[s], again[s])  # seeded
        if not m:
            assert torch.equal(out[s], images[s])  # untouched, bit for bit
            continue
        e = (out[s] == -1).all(1)  # (B, H, W): black pixels, all channels
        assert ((out[s] == -1) | (out[s] == 0)).all()  # black fill only
        frac = e.float().mean((1, 2))
        assert ((frac > 0.1) & (frac <= 0.7 + 1e-6)).all(), frac  # Table 3: up to 70% per frame, minus overlaps
        assert len({tuple(x.flatten().tolist()) for x in e}) == b  # a fresh draw per frame
        assert not torch.equal(out[s], other[s])
        erased[s] = e
    cams = [s for s in erased if s != "tactile"]
    assert len(cams) >= 2 and not torch.equal(erased[cams[0]], erased[cams[1]])  # per sensor too
    assert images["head"].abs().sum() == 0  # inputs not modified


def test_padded_prediction_is_batch_invariant(ckpt):
    runner = PolicyRunner.load(ckpt)
    g = torch.Generator().manual_seed(0)
    imgs = {s: torch.rand(6, 3, *hw, generator=g) * 2 - 1 for s, hw in zip(TINY.sensors, TINY.image_sizes, strict=True)}
    state, noise = torch.randn(6, STATE_DIM, generator=g), torch.randn(6, TINY.chunk, 12, generator=g)
    together = predict_rows(runner, imgs, state, ["press the button"] * 6, noise)
    alone = torch.cat([predict_rows(runner, {s: v[i: i + 1] for s, v in imgs.items()}, state[i: i + 1],
                                    ["press the button"], noise[i: i + 1]) for i in range(6)])
    assert torch.equal(together, alone)  # a trial's actions do not depend on who shares its policy call
    # the suites' views are channels-last (a permute of the envs' uint8 pictures): the same holds for them
    pics = {s: torch.randint(0, 256, (6, *hw, 3), generator=g, dtype=torch.uint8)
            for s, hw in zip(TINY.sensors, TINY.image_sizes, strict=True)}
    views = float_views(pics, TINY.sensors)
    assert not views[TINY.sensors[0]].is_contiguous()
    together = predict_rows(runner, views, state, ["press the button"] * 6, noise)
    alone = torch.cat([predict_rows(runner, {s: v[i: i + 1] for s, v in views.items()}, state[i: i + 1],
                                    ["press the button"], noise[i: i + 1]) for i in range(6)])
    assert torch.equal(together, alone)


def test_applicable_expands_all_and_names_the_kinds_a_regime_fits():
    segs = _one_of_each_kind()
    pairs = regimes.applicable(segs["NAV"] + segs["touch"], "all")
    assert {r for _, r in pairs} == {"Clean", "SingleUseful", "OneUseless", "RealDistractor"}
    assert len(pairs) == 2 * len(segs["NAV"]) + 4 * len(segs["touch"])
    with pytest.raises(ValueError, match=r"applies to MAN \(Clean\+NoUseless\+UsefulOnly\) segments"):
        regimes.applicable(segs["NAV"], "NoUseless")


# ------------------------------------------------------------------ Suite 2 metrics
def test_a_trial_with_the_demo_actions_succeeds_and_idle_actions_do_not():
    from egr_ms.envs.task_base import SegmentedTask
    from egr_ms.eval.policies import ENV_IMAGE_SIZES
    from egr_ms.eval.rollout import TrialEnv, TrialSpec

    segs = {s.id: s for s in SEGMENTS}
    env = TrialEnv(0, stride=8, image_sizes=ENV_IMAGE_SIZES)
    try:
        for sid in ("EGR-PressButton-v0_s100004_k1", "EGR-PressButton-v0_s100004_k0"):  # MAN press, NAV drive
            seg = segs[sid]
            for demo in (True, False):
                obs, info = env.reset(options={"trials": [TrialSpec(seg, "Clean", 0)]})
                assert obs["head"].shape == (64, 64, 3) and obs["state"].shape == (STATE_DIM,) and info["instruction"]
                acts = np.zeros((seg.budget + 8, 12), np.float32)
                if demo:
                    acts[: seg.length] = seg.actions[: seg.length]
                k, result = 0, None
                while result is None:
                    *_, info = env.step(acts[k: k + 8])
                    result, k = info.get("result"), k + 8
                r = json.loads(result)
                near = SegmentedTask.NAV_POS_TOL if seg.skill == "NAV" else 0.05  # to the work place / the button
                if demo:  # the demonstration finishes the segment exactly where it did when it was recorded
                    assert r["success"] and r["steps"] == seg.length and r["dist"] < near
                else:
                    assert not r["success"] and r["steps"] == seg.budget and r["dist"] > near
                if seg.skill == "NAV":
                    assert r["ec"] is None and r["dist_to"] == "work_place"
                    assert r["final_dist"] >= r["dist"]  # the last frame is at most as near as the nearest
                    if demo:  # at success both tolerances hold on the last frame
                        assert r["final_dist"] < near and r["final_yaw_err"] < SegmentedTask.NAV_YAW_TOL
                    else:  # idle: the base never moved from the segment's start
                        assert r["final_dist"] == pytest.approx(r["dist"], abs=1e-4)
                else:
                    assert "final_dist" not in r
                    assert r["ec"] is demo and r["dist_to"] == "focal"  # pressing the button is contact with it
    finally:
        env.close()


# ------------------------------------------------------------------ CLI
def test_cli_errors_name_the_problem(ckpt, tmp_path, capsys):
    def err(*args):
        with pytest.raises(SystemExit) as e:
            cli.main(["--ckpt", str(ckpt), "--out", str(tmp_path), "--quiet", *args])
        assert e.value.code == 2
        return capsys.readouterr().err

    assert "unknown regime 'UsefullOnly' (did you mean 'UsefulOnly'?)" in err("--regime", "UsefullOnly")
    msg = err("--regime", "RealDistractor", "--kinds", "NAV,MAN")
    assert "applies to none of the" in msg and "touch (Clean+OneUseless+SingleUseful+RealDistractor)" in msg
    other = untrained_checkpoint(tmp_path / "other.pt", ["x"], policy_config=replace(
        TINY, sensors=("head", "left_wrist", "right_wrist", "gelsight_left")))
    msg = err("--ckpt", str(other))
    assert "lack ['gelsight_left']" in msg and "the benchmark envs have sensors" in msg
    assert "several checkpoints are called ['egr']" in err("--ckpt", str(ckpt))
    assert not (tmp_path / "suite1.jsonl").exists()


def _sorted(records, drop=("video",)):
    return sorted(({k: v for k, v in r.items() if k not in drop} for r in records),
                  key=lambda r: (r["segment"], r["regime"], r.get("trial", -1)))


def test_suites_run_from_the_cli_and_resume_after_an_interruption(ckpt, press_bench, tmp_path):
    out = tmp_path / "run"
    base = ["--ckpt", f"egr={ckpt}", "--benchmark", str(press_bench), "--regime", "all", "--trials", "2",
            "--num-envs", "2", "--out", str(out), "--quiet"]
    summary = cli.main([*base, "--vector", "sync", "--record"])
    assert summary["pairs"] == 6 and summary["suite1_written"] == 6 and summary["suite2_written"] == 12
    s1, s2 = read_jsonl(out / "suite1.jsonl"), read_jsonl(out / "suite2.jsonl")
    by = {(r["segment"], r["regime"]): r for r in s1}
    for sid in PRESS:  # the same noise for both passes: Clean reproduces the full prediction exactly
        assert by[sid, "Clean"]["mse_corrupt"] == by[sid, "Clean"]["mse_full"] > 0
        assert by[sid, "Clean"]["pred_shift"] == 0.0 < by[sid, "UsefulOnly"]["pred_shift"]
        assert by[sid, "UsefulOnly"]["mse_full"] == by[sid, "Clean"]["mse_full"]
        assert by[sid, "UsefulOnly"]["mse_corrupt"] != by[sid, "UsefulOnly"]["mse_full"]
        assert by[sid, "Clean"]["frames"] == 3 and by[sid, "Clean"]["dims"] == layout.relevant_dims("MAN")
    assert {(r["segment"], r["regime"], r["trial"]) for r in s2} == {
        (s, g, k) for s in PRESS for g in ("Clean", "NoUseless", "UsefulOnly") for k in range(2)}
    assert {r["train_seed"] for r in s1 + s2} == {3}  # the checkpoint's training seed, for seed-level statistics
    for r in s2:
        assert r["method"] == "egr" and r["stride"] == TINY.chunk // 2 and 1 <= r["steps"] <= 40
        assert isinstance(r["success"], bool) and isinstance(r["ec"], bool) and 0 <= r["dist"] < 2
        assert r["steps"] == 40 or r["success"]
        video = cv2.VideoCapture(str(out / r["video"]))
        assert video.isOpened() and int(video.get(cv2.CAP_PROP_FRAME_COUNT)) == -(-r["steps"] // r["stride"])
    assert (out / "report.md").exists()

    # Interrupt: drop two trials and tear the line before them (a write cut short); drop one Suite 1 record.
    lines = (out / "suite2.jsonl").read_text().splitlines(keepends=True)
    (out / "suite2.jsonl").write_text("".join(lines[:-3]) + lines[-3][: len(lines[-3]) // 2])
    lines1 = (out / "suite1.jsonl").read_text().splitlines(keepends=True)
    (out / "suite1.jsonl").write_text("".join(lines1[:-1]))
    # Resume in worker processes this time: the records must not depend on the process layout either.
    summary = cli.main([*base, "--vector", "async", "--no-report"])
    assert summary["suite1_written"] == 1 and summary["suite2_written"] == 3
    assert _sorted(read_jsonl(out / "suite1.jsonl")) == _sorted(s1)
    assert _sorted(read_jsonl(out / "suite2.jsonl")) == _sorted(s2)
    summary = cli.main([*base, "--vector", "sync", "--stride", "3", "--suite", "1", "--no-report"])
    assert summary["suite1_written"] == 0  # nothing left to do
    with pytest.raises(SystemExit):  # another stride into the same records: refused, not mixed
        cli.main([*base, "--vector", "sync", "--stride", "3", "--suite", "2"])


# ------------------------------------------------------------------ report
def _fixtures(root):
    """Two methods' results folders: 4 MAN segments (Suite 1 NoUseless, Suite 2 Clean), 3 NAV (Suite 2 Clean)."""
    full = [0.01, 0.02, 0.03, 0.04]
    corrupt = {"vanilla": [0.02, 0.03, 0.05, 0.06], "egr": [0.011, 0.021, 0.031, 0.041]}
    nav_success = {"vanilla": [0, 1, 2], "egr": [2, 3, 4]}  # successes of 4 trials per NAV segment
    man_success = {"vanilla": [0, 0, 1, 1], "egr": [1, 2, 2, 3]}
    for m in ("vanilla", "egr"):
        d = root / m
        d.mkdir()
        s1 = [dict(suite=1, ckpt_id=f"id_{m}", ckpt=f"{m}.pt", method=m, segment=f"man{i}", kind="MAN",
                   regime="NoUseless", mse_full=full[i], mse_corrupt=corrupt[m][i],
                   pred_shift=corrupt[m][i] - full[i]) for i in range(4)]
        s2 = [dict(suite=2, ckpt_id=f"id_{m}", ckpt=f"{m}.pt", method=m, segment=f"nav{i}", kind="NAV",
                   regime="Clean", trial=k, success=k < nav_success[m][i], ec=None, dist=0.5)
              for i in range(3) for k in range(4)]
        s2 += [dict(suite=2, ckpt_id=f"id_{m}", ckpt=f"{m}.pt", method=m, segment=f"man{i}", kind="MAN",
                    regime="Clean", trial=k, success=k < man_success[m][i], ec=k < 3, dist=0.1 * (i + 1))
               for i in range(4) for k in range(4)]
        (d / "suite1.jsonl").write_text("".join(json.dumps(r) + "\n" for r in s1))
        (d / "suite2.jsonl").write_text("".join(json.dumps(r) + "\n" for r in s2))
    return full, corrupt


def _md_rows(md: str) -> list[list[str]]:
    return [[c.strip() for c in line.strip().strip("|").split(" | ")] for line in md.splitlines()
            if line.startswith("| ") and not line.startswith("|:")]


def test_report_renders_the_expected_tables(tmp_path):
    full, corrupt = _fixtures(tmp_path)
    paths = cli.main(["report", "--results", str(tmp_path / "vanilla"), str(tmp_path / "egr"),
                      "--out", str(tmp_path / "rep")])
    md = paths["md"].read_text()
    rows = _md_rows(md)
    row = {tuple(r[:2]): r for r in rows}
    # Suite 1: ratio of means, vanilla 0.16 / 0.10 - 1 = +60%, EGR +4% (bold: the lowest)
    assert row["MAN / NoUseless", "vanilla"][2:5] == ["4", "0.0250 ± 0.0065", "0.0400 ± 0.0091"]
    assert row["MAN / NoUseless", "vanilla"][5].startswith("+60.00 ± ")
    assert row["MAN / NoUseless", "egr"][5].startswith("**+4.00 ± ")
    w = stats.wilcoxon_one_sided(np.subtract(corrupt["egr"], full), np.subtract(corrupt["vanilla"], full), "delta")
    assert ["MAN / NoUseless", "EGR vs vanilla", "Delta", "4", f"{w.statistic:.1f}", tables.format_p(w.pvalue)] in rows
    # the prediction shift: EGR's is the smaller on every segment (bold), and the same test on it
    assert row["MAN / NoUseless", "egr"][6].startswith("**0.0010 ± ") and row["MAN / NoUseless", "vanilla"][6] == \
        "0.0150 ± 0.0029"
    w = stats.wilcoxon_one_sided(np.subtract(corrupt["egr"], full), np.subtract(corrupt["vanilla"], full), "less")
    assert ["MAN / NoUseless", "EGR vs vanilla", "Shift", "4", f"{w.statistic:.1f}", tables.format_p(w.pvalue)] in rows
    # Suite 2: NAV SR per segment (0, 25, 50)% -> 25.00 ± 14.43; pooled 3/12 with its Wilson interval; no EC; the
    # closest approach; no final distance (these records predate it)
    lo, hi = stats.wilson_interval(3, 12)
    nav = row["NAV / Clean", "vanilla"]
    assert nav[2] == "3" and nav[3].startswith("25.00 ± 14.43 [") and nav[4:] == [
        "3/12", f"[{100 * lo:.1f}, {100 * hi:.1f}]", "—", "0.500 ± 0.000 [0.50, 0.50]", "—"]
    mean, se = stats.mean_se([25.0, 50.0, 50.0, 75.0])  # EGR's MAN SR per segment
    man = row["MAN / Clean", "egr"]
    assert man[3].startswith(f"**{mean:.2f} ± {se:.2f} [") and man[4] == "8/16"
    assert row["MAN / Clean", "vanilla"][6] == row["MAN / Clean", "egr"][6] == "75.00 ± 0.00 [75.0, 75.0]"  # a tie
    f = stats.fisher_exact(8, 16, 2, 16)
    assert ["MAN / Clean", "EGR vs vanilla", "8/16", "2/16", f"{f.odds_ratio:.2f}", tables.format_p(f.pvalue)] in rows
    assert md.count("EGR vs vanilla") == 2 + 5 + 2  # Suite 1 Delta, Shift; Suite 2 Wilcoxon SR/Dist, SR/EC/Dist; Fisher
    tex = paths["tex"].read_text()
    assert tex.count(r"\begin{table}") == 5 and r"\textbf{+4.00 $\pm$" in tex
    for kind in ("NAV", "MAN"):
        img = cv2.imread(str(paths[f"suite2_sr_{kind}"]))
        assert img is not None and img.shape[0] > 100
    (tmp_path / "egr2").mkdir()
    (tmp_path / "egr2" / "suite2.jsonl").write_text(
        (tmp_path / "egr" / "suite2.jsonl").read_text().replace("id_egr", "id_other"))
    with pytest.raises(ValueError, match="share a method name"):  # two checkpoints, one name
        report.render([tmp_path / "egr", tmp_path / "egr2"], tmp_path / "rep2")


def test_entanglement_counts_a_significant_suite2_success_drop(tmp_path):
    """6 MAN segments: NoUseless takes vanilla from 3 to 1 success of 4 everywhere (p = 2^-6), UsefulOnly changes
    nothing (p = 1): entanglement shows in one cell of two."""
    from egr_ms.analysis.study import study_markdown

    wins = {"Clean": 3, "NoUseless": 1, "UsefulOnly": 3}
    recs = [dict(suite=2, ckpt_id="id_v", ckpt="v.pt", method="vanilla", segment=f"man{i}", kind="MAN", regime=reg,
                 trial=k, success=k < w, ec=None, dist=0.1) for reg, w in wins.items() for i in range(6)
            for k in range(4)]
    (tmp_path / "v").mkdir()
    (tmp_path / "v" / "suite2.jsonl").write_text("".join(json.dumps(r) + "\n" for r in recs))
    md = study_markdown([tmp_path / "v"])
    assert ("**holds in part** (1 of 2 cells). MAN/NoUseless: Suite 1 not run, Suite 2 SR -50.0 points "
            "(p = 0.016, MDE n/a, 6 segments); MAN/UsefulOnly: Suite 1 not run, Suite 2 SR +0.0 points (p = 1.000"
            ) in md  # MDE n/a: every segment moves by the same 50 points, no spread


def test_study_summary_puts_the_paper_beside_ours_and_checks_the_claims(tmp_path):
    from egr_ms.analysis.study import study_markdown

    _fixtures(tmp_path)
    md = study_markdown([tmp_path / "vanilla", tmp_path / "egr"], inference_ratio=1.02)
    rows = {r[0]: r for r in _md_rows(md)}
    # Suite 2 Clean: NAV vanilla 3 of 12 trials = 25.0 %, EGR 9 of 12 = 75.0 %; the paper's numbers beside them
    assert rows["NAV / Clean"][2:] == ["25.0", "75.0", "42.3 / 40.0 / 40.9"]
    # Suite 1 MAN NoUseless: vanilla ratio of means 0.04 / 0.025 - 1 = +60 %
    assert rows["MAN / NoUseless"][2].startswith("+60.0")
    # NAV: EGR 2 more successes of 4 on every segment, differences without spread: no MDE to give
    assert np.isnan(stats.minimal_detectable_effect(np.array([2, 2, 2]) * 25.0))
    assert "3. *Clean success is not hurt* (EGR within 5 points of vanilla; MDE: the smallest difference a paired " \
           "test would detect here): **holds**. NAV: +50.0 points (MDE n/a)" in md
    assert "4. *Zero inference overhead*: **holds** (inference time EGR / vanilla = 1.020" in md
    # all 4 segments rise, but 4 pairs cannot reach p < 0.05 one-sided (the smallest p is 1/16): not claimed
    assert "**does not hold** (0 of 1 cells). MAN/NoUseless: Suite 1 +60.0% (p = 0.062), Suite 2 not run." in md
    assert "2. *EGR raises corrupted-input success" in md and "**not measurable**. no EGR records" in md


def test_study_claim_2_gives_each_test_its_mde_and_over_seeds_its_bootstrap_interval(tmp_path):
    from egr_ms.analysis.study import study_markdown

    wins = {"vanilla": [0, 1, 0, 1, 0, 0], "egr": [2, 2, 1, 2, 2, 1]}  # successes of 2 trials per segment and seed
    for m, won in wins.items():
        recs = [dict(suite=2, ckpt_id=f"{m}{k}", ckpt=f"{m}{k}.pt", method=m, train_seed=k, segment=f"man{i}",
                     kind="MAN", regime="NoUseless", trial=t, success=t < won[i], ec=True, dist=0.1)
                for k in (0, 1) for i in range(6) for t in range(2)]
        (tmp_path / m).mkdir()
        (tmp_path / m / "suite2.jsonl").write_text("".join(json.dumps(r) + "\n" for r in recs))
    md = study_markdown([tmp_path / "vanilla", tmp_path / "egr"])
    claim = next(line for line in md.splitlines() if line.startswith("2. "))
    d = (np.array(wins["egr"]) - np.array(wins["vanilla"])) * 50.0  # per-segment SR difference, points
    mde = stats.minimal_detectable_effect(d)
    assert f"MAN/NoUseless vs vanilla: {d.mean():+.1f} points, p = 0.016, MDE {mde:.1f}; over seeds 2 / 2: " in claim
    assert "P(improvement) " in claim and stats.EXACT_WILCOXON in claim
    assert "a floor" not in claim


def test_study_claim_2_names_a_floor_instead_of_an_mde_of_zero(tmp_path):
    from egr_ms.analysis.study import study_markdown

    for m in ("vanilla", "egr"):  # every trial of both fails under touch SingleUseful
        recs = [dict(suite=2, ckpt_id=m, ckpt=f"{m}.pt", method=m, train_seed=0, segment=f"touch{i}", kind="touch",
                     regime="SingleUseful", trial=t, success=False, ec=True, dist=0.1)
                for i in range(5) for t in range(2)]
        (tmp_path / m).mkdir()
        (tmp_path / m / "suite2.jsonl").write_text("".join(json.dumps(r) + "\n" for r in recs))
    claim = next(line for line in study_markdown([tmp_path / "vanilla", tmp_path / "egr"]).splitlines()
                 if line.startswith("2. "))
    assert ("touch/SingleUseful vs vanilla: +0.0 points, p = 1.000, MDE n/a (both 0% on every segment: a floor, "
            "which no test can tell apart)") in claim


def test_study_claim_5_checks_egrs_suite1_ratio_in_every_seed_and_over_segments(tmp_path):
    """Two seeds, 6 MAN NoUseless segments: EGR's Delta is below vanilla's on every segment of both seeds (lower
    Ratio in both, p = 1/64 over seed-averaged segments); against ModDrop it is lower in seed 0 only. So the claim
    holds in 1 of 2 comparisons."""
    from egr_ms.analysis.study import study_markdown

    full = [0.01, 0.02, 0.03, 0.04, 0.05, 0.06]
    extra = {"vanilla": ([0.02] * 6, [0.01] * 6), "egr": ([0.001] * 6, [0.002] * 6),  # seed 0, seed 1 Delta
             "moddrop": ([0.005] * 6, [0.0] * 6)}
    for m, deltas in extra.items():
        recs = [dict(suite=1, ckpt_id=f"{m}{k}", ckpt=f"{m}{k}.pt", method=m, train_seed=k, segment=f"man{i}",
                     kind="MAN", regime="NoUseless", mse_full=full[i], mse_corrupt=full[i] + deltas[k][i],
                     pred_shift=deltas[k][i]) for k in (0, 1) for i in range(6)]
        (tmp_path / m).mkdir()
        (tmp_path / m / "suite1.jsonl").write_text("".join(json.dumps(r) + "\n" for r in recs))
    md = study_markdown([tmp_path / m for m in extra])
    claim = next(line for line in md.splitlines() if line.startswith("5. "))
    assert "with 2 seeds, lower in all 2 has probability 1/4 by chance alone): **holds in part** (1 of 2 " \
        "comparisons)" in claim
    # Ratio of means per seed: vanilla 0.02 / 0.035 -> +57%, 0.01 / 0.035 -> +29%; EGR +3%, +6%; ModDrop +14%, +0%
    assert "MAN/NoUseless vs vanilla: lower in 2 of 2 seeds (Ratio % per seed, EGR vs vanilla: +3 vs +57, +6 vs +29)" \
        ", p = 0.016 over 6 segments" in claim
    assert "MAN/NoUseless vs moddrop: lower in 1 of 2 seeds" in claim


def test_report_gives_man_approach_and_in_contact_segments_their_own_rows(tmp_path):
    """Records carrying the benchmark's phase add "MAN approach" and "MAN in contact" rows beside the MAN row,
    each over its own segments; records without a phase (older runs) only fill the MAN row."""
    recs = [dict(suite=2, ckpt_id="id_v", ckpt="v.pt", method="vanilla", segment=f"man{i}", kind="MAN",
                 phase="approach" if i < 3 else "in_contact", regime="Clean", trial=k, success=i >= 3 or k == 0,
                 ec=True, dist=0.05) for i in range(5) for k in range(2)]
    (tmp_path / "v").mkdir()
    (tmp_path / "v" / "suite2.jsonl").write_text("".join(json.dumps(r) + "\n" for r in recs))
    row = {tuple(r[:2]): r for r in _md_rows(report.render([tmp_path / "v"], tmp_path / "rep")["md"].read_text())}
    assert row["MAN / Clean", "vanilla"][2] == "5" and row["MAN / Clean", "vanilla"][4] == "7/10"
    assert row["MAN approach / Clean", "vanilla"][2] == "3" and row["MAN approach / Clean", "vanilla"][4] == "3/6"
    assert row["MAN in contact / Clean", "vanilla"][4] == "4/4"
    for r in recs:
        del r["phase"]
    (tmp_path / "v" / "suite2.jsonl").write_text("".join(json.dumps(r) + "\n" for r in recs))
    rows = {tuple(r[:2]) for r in _md_rows(report.render([tmp_path / "v"], tmp_path / "rep2")["md"].read_text())}
    assert ("MAN / Clean", "vanilla") in rows and not any(c.startswith("MAN approach") for c, _ in rows)


def test_bare_eval_finds_the_policies_train_wrote_by_default(ckpt, press_bench, tmp_path, monkeypatch, capsys):
    """`python -m egr_ms.eval --regime ...` with no --ckpt and --out evaluates every
    runs/<profile>/train/<method>/policy.pt (the train command's default folder) into runs/<profile>/eval; with no
    such policy it says where it looked."""
    import shutil

    monkeypatch.chdir(tmp_path)
    with pytest.raises(SystemExit) as e:
        cli.main(["--regime", "Clean", "--quiet"])
    assert e.value.code == 2 and "no trained policy under runs/quick/train/<method>/policy.pt" in \
        capsys.readouterr().err
    (tmp_path / "runs/quick/train/egr").mkdir(parents=True)
    shutil.copy(ckpt, tmp_path / "runs/quick/train/egr/policy.pt")
    summary = cli.main(["--regime", "Clean", "--suite", "1", "--benchmark", str(press_bench), "--quiet",
                        "--no-report"])
    assert summary["methods"] == ["egr"] and summary["out"] == "runs/quick/eval"
    assert summary["suite1_written"] == 2 and (tmp_path / "runs/quick/eval/suite1.jsonl").exists()


def test_report_over_training_seeds_compares_egr_with_a_stratified_bootstrap(tmp_path):
    """Two seeds per method, 6 NAV segments, 2 trials each: EGR succeeds on every trial, vanilla on one trial of
    each segment. The report keeps each seed's checkpoint apart, tables SR per seed, and compares over seeds."""
    recs = [dict(suite=2, ckpt_id=f"id_{m}_{k}", ckpt=f"{m}{k}.pt", method=m, train_seed=k, segment=f"nav{i}",
                 kind="NAV", regime="Clean", trial=t, success=(m == "egr") or t == 0, ec=None, dist=0.1)
            for m in ("vanilla", "egr") for k in (0, 1) for i in range(6) for t in range(2)]
    (tmp_path / "r").mkdir()
    (tmp_path / "r" / "suite2.jsonl").write_text("".join(json.dumps(r) + "\n" for r in recs))
    md = report.render([tmp_path / "r"], tmp_path / "rep")["md"].read_text()
    rows = _md_rows(md)
    assert ["egr", "1", "id_egr_1", "egr1.pt"] in rows  # one checkpoint row per (method, seed)
    assert ["NAV / Clean", "vanilla", "1", "6", "50.0"] in rows and ["NAV / Clean", "egr", "0", "6", "100.0"] in rows
    over = [r for r in rows if r[:2] == ["NAV / Clean", "EGR vs vanilla"] and r[2] == "2 / 2"]
    assert len(over) == 1
    _, _, _, n_seg, diff, poi, p, mde = over[0]
    w = stats.wilcoxon_one_sided([100.0] * 6, [50.0] * 6, "sr")
    assert n_seg == "6" and diff == "+50.0 [+50.0, +50.0]" and poi == "1.00 [1.00, 1.00]"
    assert p == tables.format_p(w.pvalue) and mde == "n/a"  # no spread in the differences: no MDE
    (tmp_path / "r" / "suite2.jsonl").write_text("".join(json.dumps(r | {"ckpt_id": f"{r['method']}{r['trial']}"})
                                                         + "\n" for r in recs if r["train_seed"] == 0))
    with pytest.raises(ValueError, match="share a method name and training seed"):
        report.render([tmp_path / "r"], tmp_path / "rep2")


def test_report_tests_nav_final_distance_where_the_records_have_it(tmp_path):
    recs = [dict(suite=2, ckpt_id=f"id_{m}", ckpt=f"{m}.pt", method=m, segment=f"nav{i}", kind="NAV",
                 regime="Clean", trial=t, success=False, ec=None, dist=0.2, final_dist=(0.1 if m == "egr" else 0.3) + i,
                 final_yaw_err=0.0) for m in ("vanilla", "egr") for i in range(6) for t in range(2)]
    (tmp_path / "r").mkdir()
    (tmp_path / "r" / "suite2.jsonl").write_text("".join(json.dumps(r) + "\n" for r in recs))
    rows = _md_rows(report.render([tmp_path / "r"], tmp_path / "rep")["md"].read_text())
    nav = {r[1]: r for r in rows if r[0] == "NAV / Clean" and r[1] in ("vanilla", "egr")}
    assert nav["egr"][-1].startswith("**2.600 ± ") and nav["vanilla"][-1].startswith("2.800 ± ")  # lower is better
    w = stats.wilcoxon_one_sided([0.1 + i for i in range(6)], [0.3 + i for i in range(6)], "final_dist")
    assert ["Final dist", "NAV / Clean", "EGR vs vanilla", "6", "6", f"{w.statistic:.1f}",
            tables.format_p(w.pvalue)] in rows and w.pvalue == 1 / 64  # every segment nearer: the exact floor


def test_suite1_over_seeds_averages_each_segment_over_its_seeds(tmp_path):
    """Two shards' Suite 1 records of one method: each segment's MSEs are the mean over the seeds, in the study's
    Ratio and in the report's table (not the first seed's record)."""
    from egr_ms.analysis.study import _suite1_ratio

    full = {0: [0.10, 0.20, 0.30], 1: [0.30, 0.40, 0.10]}
    corrupt = {0: [0.20, 0.20, 0.30], 1: [0.60, 0.80, 0.20]}
    recs = [dict(suite=1, ckpt_id=f"v{k}", ckpt=f"v{k}.pt", method="vanilla", train_seed=k, segment=f"man{i}",
                 kind="MAN", regime="NoUseless", mse_full=full[k][i], mse_corrupt=corrupt[k][i], pred_shift=0.01 * k,
                 mse_const=0.5) for k in (0, 1) for i in range(3)]
    f, c = np.mean([full[0], full[1]], 0), np.mean([corrupt[0], corrupt[1]], 0)
    ratio, n, _ = _suite1_ratio(recs, "MAN", "NoUseless")["vanilla"]
    assert n == 3 and ratio == pytest.approx(100 * (c.mean() / f.mean() - 1))
    rows, _ = report.suite1_rows(recs)
    assert rows[0]["Full MSE"] == tables.format_mse(*stats.mean_se(f))
    assert rows[0]["Shift"].startswith("0.0050")


def test_the_base_is_a_row_of_its_own_and_changes_no_claim(tmp_path):
    """The base evaluated as run and method "base" (the pipeline's eval/base): a column of the headline tables and
    a row of the report, while the claims still compare EGR with vanilla."""
    from egr_ms.analysis.study import study_markdown

    _fixtures(tmp_path)
    (tmp_path / "base").mkdir()
    for suite in ("suite1.jsonl", "suite2.jsonl"):
        rows = [json.loads(line) for line in (tmp_path / "vanilla" / suite).read_text().splitlines()]
        (tmp_path / "base" / suite).write_text("".join(json.dumps(r | dict(method="base", ckpt_id="id_b")) + "\n"
                                                       for r in rows))
    without = study_markdown([tmp_path / "vanilla", tmp_path / "egr"], inference_ratio=1.02)
    md = study_markdown([tmp_path / "vanilla", tmp_path / "base", tmp_path / "egr"], inference_ratio=1.02)
    rows = {r[0]: r for r in _md_rows(md)}
    assert rows["NAV / Clean"][2:] == ["25.0", "25.0", "75.0", "42.3 / 40.0 / 40.9"]  # vanilla, base, egr
    claims = lambda text: text[text.index("## The paper's claims"):]  # noqa: E731
    assert claims(md) == claims(without)
    rendered = report.render([tmp_path / "vanilla", tmp_path / "base", tmp_path / "egr"], tmp_path / "rep")
    assert "base" in rendered["md"].read_text()


def test_report_names_a_run_that_lacks_segments_others_have(tmp_path, caplog):
    """vanilla seed 1 has 4 of the 6 NAV segments: every NAV comparison shrinks to 4, and the report and the console
    say which run lacks which segments; complete runs raise no such row."""
    gaps = {("vanilla", 1, 4), ("vanilla", 1, 5)}
    recs = [dict(suite=2, ckpt_id=f"id_{m}_{k}", ckpt=f"{m}{k}.pt", method=m, train_seed=k, segment=f"nav{i}",
                 kind="NAV", regime="Clean", trial=0, success=m == "egr", ec=None, dist=0.1)
            for m in ("vanilla", "egr") for k in (0, 1) for i in range(6) if (m, k, i) not in gaps]
    (tmp_path / "r").mkdir()
    (tmp_path / "r" / "suite2.jsonl").write_text("".join(json.dumps(r) + "\n" for r in recs))
    with caplog.at_level("WARNING"):
        rows = _md_rows(report.render([tmp_path / "r"], tmp_path / "rep")["md"].read_text())
    assert ["2", "NAV / Clean", "vanilla seed 1", "2 of 6", "nav4, nav5"] in rows
    assert "vanilla seed 1 lacks 2 of 6 segments of Suite 2, NAV / Clean" in caplog.text
    assert [r for r in rows if r[:3] == ["NAV / Clean", "EGR vs vanilla", "2 / 2"]][0][3] == "4"  # n_seg over seeds
    assert report.incomplete_runs([r for r in recs if r["method"] == "egr"], "2") == []


def test_study_shows_each_seeds_competence_against_the_targets(tmp_path):
    """Two vanilla seeds: NAV 1 and 3 successes of 4 trials, MAN approach 2 of 4 in both, Suite 1 below the constant
    on 1 and 2 of 2 segments: pooled per seed, the spread between them, and the targets' row."""
    s2 = [dict(suite=2, ckpt_id=f"v{k}", ckpt=f"v{k}.pt", method="vanilla", train_seed=k, segment=f"{kind}{i}",
               kind=kind.upper(), phase=phase, regime="Clean", trial=t, success=t < won, ec=None, dist=0.1)
          for k, nav in ((0, (1, 0)), (1, (2, 1)))
          for kind, phase, wins in (("nav", None, nav), ("man", "approach", (1, 1)))
          for i, won in enumerate(wins) for t in range(2)]
    s1 = [dict(suite=1, ckpt_id=f"v{k}", ckpt=f"v{k}.pt", method="vanilla", train_seed=k, segment=f"nav{i}",
               kind="NAV", regime="Clean", mse_full=0.01, mse_const=0.02 if i < below else 0.005, mse_corrupt=0.01)
          for k, below in ((0, 1), (1, 2)) for i in range(2)]
    (tmp_path / "v").mkdir()
    for name, recs in (("suite1.jsonl", s1), ("suite2.jsonl", s2)):
        (tmp_path / "v" / name).write_text("".join(json.dumps(r) + "\n" for r in recs))
    from egr_ms.analysis.study import study_markdown

    md = study_markdown([tmp_path / "v"])
    section = md[md.index("## Competence per training seed"):md.index("## The paper's claims")]
    rows = _md_rows(section)
    assert rows[0] == ["Method", "seed", "NAV", "MAN approach", "MAN in contact", "touch", "Suite 1 < const"]
    assert rows[1] == ["vanilla", "0", "1/4 (25%)", "2/4 (50%)", "n/a", "n/a", "1/2 (50%)"]
    assert rows[2] == ["vanilla", "1", "3/4 (75%)", "2/4 (50%)", "n/a", "n/a", "2/2 (100%)"]
    assert rows[3] == ["vanilla", "spread", "50 points", "0 points", "n/a", "n/a", "50 points"]
    assert rows[4][:4] == ["target (vanilla)", "", ">= 50%", ">= 50%"] and rows[4][-1] == ">= 80%"


def test_study_puts_the_spread_between_seeds_beside_the_difference_between_methods(tmp_path):
    """MAN NoUseless, 4 segments of 2 trials: vanilla's seeds at 25% and 75% (spread 50), EGR's at 50% and 62.5%:
    EGR - vanilla is +6.2 points, below the seeds' 50, so the seeds decide; in Clean both EGR seeds win every trial
    and vanilla's none: +100 points against a spread of 0, the methods decide."""
    wins = {("vanilla", 0): [1, 0, 1, 0], ("vanilla", 1): [2, 2, 1, 1], ("egr", 0): [1, 1, 1, 1],
            ("egr", 1): [2, 1, 1, 1]}
    recs = []
    for (m, k), won in wins.items():
        recs += [dict(suite=2, ckpt_id=f"{m}{k}", ckpt=f"{m}{k}.pt", method=m, train_seed=k, segment=f"man{i}",
                      kind="MAN", regime=regime, trial=t, success=(t < w) if regime == "NoUseless" else m == "egr",
                      ec=None, dist=0.1)
                 for regime in ("Clean", "NoUseless") for i, w in enumerate(won) for t in range(2)]
    (tmp_path / "r").mkdir()
    (tmp_path / "r" / "suite2.jsonl").write_text("".join(json.dumps(r) + "\n" for r in recs))
    from egr_ms.analysis.study import study_markdown

    md = study_markdown([tmp_path / "r"])
    rows = {r[0]: r for r in _md_rows(md[md.index("## Seeds against methods"):])}
    assert rows["Condition"] == ["Condition", "n_seg", "vanilla", "egr", "widest seed spread", "EGR - vanilla",
                                 "EGR - moddrop", "decides"]
    assert rows["MAN / NoUseless"] == ["MAN / NoUseless", "4", "50.0 [25, 75]", "56.2 [50, 62]", "50.0", "+6.2", "—",
                                       "seeds"]
    assert rows["MAN / Clean"][4:] == ["0.0", "+100.0", "—", "methods"]


def test_a_variant_is_tested_against_the_baselines_at_its_own_seeds(tmp_path, capsys):
    """scripts/variant_vs_baselines.py: egr_x10 at seeds 0 and 1 succeeds on every trial, vanilla on half (seeds
    0 to 2), EGR never. The variant takes EGR's place (EGR's own records dropped), against vanilla at seeds 0, 1; a run
    without its done.json is still evaluating and is not read."""
    import importlib.util
    from pathlib import Path

    path = Path(__file__).parents[1] / "scripts" / "variant_vs_baselines.py"
    spec = importlib.util.spec_from_file_location("variant_vs_baselines", path)
    script = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(script)
    runs = {**{("egr_x10", k): 1.0 for k in (0, 1)}, **{("vanilla", k): 0.5 for k in (0, 1, 2)},
            **{("egr", k): 0.0 for k in (0, 1)}}
    for (m, k), rate in runs.items():
        recs = [dict(suite=2, ckpt_id=f"{m}{k}", ckpt=f"{m}{k}.pt", method=m, train_seed=k, segment=f"nav{i}",
                     kind="NAV", regime="Clean", trial=t, success=t < 2 * rate, ec=None, dist=0.1)
                for i in range(6) for t in range(2)]
        (tmp_path / "eval" / f"{m}{k}").mkdir(parents=True)
        (tmp_path / "eval" / f"{m}{k}" / "suite2.jsonl").write_text("".join(json.dumps(r) + "\n" for r in recs))
        (tmp_path / "eval" / f"{m}{k}" / "done.json").write_text("{}")
    s1, s2 = report.load_records(sorted((tmp_path / "eval").iterdir()))
    arm = script.as_test_arm(s2, "egr_x10", ["vanilla"])
    assert {(r["method"], r["train_seed"]) for r in arm} == {(m, k) for m in ("egr", "vanilla") for k in (0, 1)}
    assert all(r["success"] for r in arm if r["method"] == "egr")  # the variant's records, under EGR's name
    script.main(["egr_x10", "--results", str(tmp_path), "--baselines", "vanilla"])
    rows = _md_rows(capsys.readouterr().out)
    assert [r[:5] for r in rows if r[1] == "egr_x10 vs vanilla"] == [
        ["NAV / Clean", "egr_x10 vs vanilla", "2 / 2", "6", "+50.0 [+50.0, +50.0]"]]
    with pytest.raises(SystemExit, match="no records of method 'moddrop'"):
        script.main(["egr_x10", "--results", str(tmp_path)])
    (tmp_path / "eval" / "vanilla1" / "done.json").unlink()  # still evaluating: not read
    with pytest.raises(SystemExit, match=r"vanilla has no records at egr_x10's training seeds \[1\]"):
        script.main(["egr_x10", "--results", str(tmp_path), "--baselines", "vanilla"])
    with pytest.raises(SystemExit, match="no eval/ folder in"):
        script.main(["egr_x10", "--results", str(tmp_path / "eval")])
