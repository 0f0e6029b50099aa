"""Method presets (``spinemocap/methods``): ``track --method``, ``spinemocap methods``, and the
``paper`` preset's choices being the ones ``docs/methods.md`` lists."""

from __future__ import annotations

import logging
import tomllib
from pathlib import Path

import pytest

from spinemocap.cli.main import run
from spinemocap.config import resolve_config
from spinemocap.errors import ConfigError
from spinemocap.layout import kinesio_layout
from spinemocap.methods import merge_layers, method_names, method_text, method_values
from spinemocap.options import from_options
from spinemocap.stages.candidates import CandidateParams
from spinemocap.stages.edges import EdgeParams
from spinemocap.stages.fit.fitter import VariantParams
from spinemocap.synth import CaptureInfo

DOCS = Path(__file__).resolve().parents[1] / "docs"


def _stage_params(config):
    return (CandidateParams(**config.candidate_options), EdgeParams(**{**config.edge_options, **config.solver_options}),
            from_options(VariantParams, config.mrf_options, where="mrf_options"))


def test_the_shipped_presets_are_valid_configs() -> None:
    assert {"default", "paper"} <= set(method_names())
    for name in method_names():
        values = tomllib.loads(method_text(name))
        assert "method" not in values
        config = resolve_config({}, {"method": name})
        assert config.method == name
        _stage_params(config)  # every stage accepts the preset's options


def test_default_preset_is_exactly_the_defaults() -> None:
    """``--method default`` writes the defaults out: every stage gets the parameters of no method."""
    preset, plain = resolve_config({}, {"method": "default"}), resolve_config({}, {})
    assert _stage_params(preset) == _stage_params(plain)
    for key in ("tape_detector", "dot_detector", "solver", "mrf", "temporal", "learn_tape_colour"):
        assert getattr(preset, key) == getattr(plain, key), key
    from spinemocap_detectors.dots import CentroidDotDetector

    a, b = CentroidDotDetector(**preset.dot_detector_options), CentroidDotDetector()
    assert vars(a) == vars(b)


def test_paper_preset_choices(caplog: pytest.LogCaptureFixture) -> None:
    """The choices docs/methods.md lists for ``paper``, as the stages receive them."""
    with caplog.at_level(logging.WARNING, logger="spinemocap"):
        config = resolve_config({}, {"method": "paper"})
    # no weights: the classical detector, and exactly one message saying so
    assert config.tape_detector == "classical" and config.tape_detector_options == {}
    fallback = [r for r in caplog.records if "weights" in r.getMessage()]
    assert len(fallback) == 1 and "classical" in fallback[0].getMessage()
    assert config.mrf == "pbp" and config.temporal is False and config.dot_detector == "centroid"
    candidates, edges, variant = _stage_params(config)
    assert candidates.merge == "average"
    assert not (candidates.resolve_shared_blobs or candidates.prune_unseen)
    assert candidates.prune_dominated  # the one step kept that the paper lacks (docs/methods.md)
    layout = kinesio_layout()
    band, n_e, bounds, _ = edges.resolved(layout)
    assert edges.edge_count == "decreasing" and edges.objective == "lexicographic"
    assert edges.support_weight == 0 and edges.point_cost == 0
    assert n_e == layout.paper_n_e() == 61  # the paper's formula for 9 rows
    assert bounds == layout.lp_neighbour_bounds == (6, 12)  # Eq. 4-5, unrelaxed
    assert band == layout.edge_band_mm
    assert variant.template.search is False and variant.template.warm_start is False
    assert variant.supplement_cloud is False
    assert variant.mrf1.weights.theta_stretch == 0 and variant.mrf1.weights.theta_hand == 0
    assert variant.mrf1.k_nearest > 0 and variant.mrf1.schedule.walkers == 0
    m2 = variant.mrf2
    assert m2.mobility and m2.k_nearest > 0 and not m2.blob_rays and m2.schedule.walkers == 0
    assert m2.weights.blob_weight == 0 and m2.weights.measured_residual_ratio == 0
    assert m2.weights.relief_window_mm == 0


def test_paper_preset_with_weights_keeps_maskrcnn(caplog: pytest.LogCaptureFixture) -> None:
    with caplog.at_level(logging.WARNING, logger="spinemocap"):
        config = resolve_config({}, {"method": "paper", "tape_detector_options": {"weights": "w.pt"}})
    assert config.tape_detector == "maskrcnn"
    assert config.tape_detector_options == {"refine": "none", "weights": "w.pt"}
    assert not caplog.records


def test_layers_merge_table_by_table_and_plugin_options_follow_their_plugin() -> None:
    config = resolve_config({"edge_options": {"point_cost": 1.0}}, {"method": "paper", "mrf": "fast"})
    assert config.mrf == "fast"
    assert config.edge_options["point_cost"] == 1.0 and config.edge_options["edge_count"] == "decreasing"
    # another detector than the preset's: the preset's detector options are not passed to it
    config = resolve_config({}, {"method": "paper", "dot_detector": "centroid", "tape_detector": "classical"})
    assert config.tape_detector == "classical" and config.tape_detector_options == {}
    assert config.dot_detector_options == method_values("paper")["dot_detector_options"]
    assert merge_layers({"a": {"b": 1, "c": 2}}, {"a": {"c": 3}}, {"d": None}) == {"a": {"b": 1, "c": 3}}
    # a config file may name the method itself
    assert resolve_config({"method": "paper"}).mrf == "pbp"


def test_unknown_method_is_one_clear_error() -> None:
    with pytest.raises(ConfigError, match=r"unknown method 'nope'.*default, paper"):
        resolve_config({}, {"method": "nope"})


def test_methods_command(capsys: pytest.CaptureFixture[str]) -> None:
    assert run(["methods"]) == 0
    out = capsys.readouterr().out
    for name in method_names():
        assert any(line.startswith(name + " ") for line in out.splitlines()), name
    assert run(["methods", "paper"]) == 0
    shown = capsys.readouterr().out
    assert shown == method_text("paper")
    assert tomllib.loads(shown)["mrf"] == "pbp"
    assert run(["methods", "nope"]) == ConfigError.exit_code
    assert "unknown method" in capsys.readouterr().err


def test_docs_list_every_paper_deviation() -> None:
    """docs/methods.md names every option in which ``paper`` differs from ``default``."""
    text = (DOCS / "methods.md").read_text()
    paper, default = method_values("paper"), method_values("default")

    def leaves(d: dict, prefix: str = "") -> dict[str, object]:
        out: dict[str, object] = {}
        for k, v in d.items():
            out.update(leaves(v, f"{prefix}{k}.") if isinstance(v, dict) else {f"{prefix}{k}": v})
        return out

    p, d = leaves(paper), leaves(default)
    differing = [k for k in p if k in d and p[k] != d[k]]
    assert len(differing) > 10
    for key in differing:
        leaf = key.split(".")[-1]
        assert f"`{leaf}`" in text or f"`{leaf} = " in text, key


@pytest.mark.slow
def test_track_method_paper_end_to_end(render_capture, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """``track --method paper`` on a rendered capture with moderate occlusion passes evaluate, and the
    track's records show what ran: the plain template, the LP loop, particle BP with the paper's
    proposals in both MRFs, per frame."""
    from spinemocap.evaluation.tracks import evaluate_track
    from spinemocap.io.track import read_track

    info: CaptureInfo = render_capture(preset="small", n_frames=3, seed=3, occluders="moderate")
    out = tmp_path / "paper.npz"
    assert run(["track", str(info.session_dir), "-o", str(out), "--method", "paper", "-q"]) == 0
    err = capsys.readouterr().err
    assert err.count("was given no weights file") == 1  # the fallback is said once
    track = read_track(out)
    assert track.meta.config["method"] == "paper" and track.meta.config["temporal"] is False
    assert track.meta.config["tape_detector"] == "classical"
    ev = evaluate_track(track, info.session_dir)
    # tolerance (docs/methods.md): on `small` renders the paper's method is within 1.5 mm on average
    assert ev.completeness >= 0.95, ev.completeness
    assert ev.label_accuracy == 1.0
    assert ev.overall.mean_mm < 1.5, ev.overall.mean_mm
    for record in track.meta.frames:
        assert record.state == "ok", record.reason
        d = record.diagnostics
        assert d["lp_solves"] >= 1 and d["n_e"] == 61 and d["n_e_used"] <= 61
        assert d["neighbour_bounds"] == [6, 12]
        fit = d["fit"]
        assert fit["variant"] == "pbp" and fit["template"] == "plain"
        for stage in ("mrf1", "mrf2"):
            assert fit[stage]["optimiser"] == "particle_bp", stage
            proposals = fit[stage]["proposals"]
            assert proposals["mobility"] > 0 and proposals["k_nearest"] > 0 and proposals["walk"] == 0, stage
        assert fit["mrf2"]["proposals"]["blob_rays"] == 0
    # the equality loop, not one capped solve: under occlusion n_e = 61 is infeasible, so the loop
    # solved again with n − 1, n − 2, … (from n = min(n_e, candidate edges)) and settled on the
    # first feasible count
    looped = [r.diagnostics for r in track.meta.frames if r.diagnostics["lp_solves"] > 1]
    assert looped
    for d in looped:
        assert d["n_e_used"] == min(61, d["n_candidate_edges"]) - d["lp_solves"] + 1 == d["n_selected_edges"]
    assert run(["evaluate", str(out), str(info.session_dir)]) == 0
