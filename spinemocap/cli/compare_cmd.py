"""``spinemocap compare TRACK``: against a mesh sequence (SMPL/MoSh fits, synthetic meshes) and planes;
``spinemocap compare mosh``: the MoSh-style body fit to markers (docs/comparisons.md)."""

from __future__ import annotations

import json
from pathlib import Path
from typing import TYPE_CHECKING, Annotated, Any

import numpy as np
import typer
from numpy.typing import NDArray
from typer.core import TyperCommand

if TYPE_CHECKING:
    from typer._click.core import Context

from spinemocap.errors import UsageError


def compare(
    track: Annotated[Path, typer.Argument(help="Track file.")],
    mesh: Annotated[Path | None, typer.Option(
        help="Mesh sequence with consistent vertex ids: .npz (vertices T×V×3, faces F×3, optional units and frames), a "
             "synthetic session folder (its own mesh), or SMPL parameters (.npz with poses/trans) with "
             "--body-model.")] = None,
    body_model: Annotated[Path | None, typer.Option(help="Folder of SMPL/SMPL-H/SMPL-X model files (needs smplx).")
                          ] = None,
    truth: Annotated[Path | None, typer.Option(help="Synthetic session with ground truth.")] = None,
    register_from: Annotated[str, typer.Option(
        help="Register the tape on the mesh from: track, truth, or a CSV file of label,x,y,z.")] = "track",
    points_unit: Annotated[str, typer.Option(help="Unit of the CSV points: m, cm or mm.")] = "m",
    reference_frame: Annotated[int | None, typer.Option(
        help="Session frame to register on (default: the earliest with the most dots).")] = None,
    planes: Annotated[list[int] | None, typer.Option(
        "--planes", help="Plane baseline with 1, 2 or 3 planes (repeat for several).")] = None,
    keypoints: Annotated[str, typer.Option(
        help="Plane keypoints: auto, mesh, dots, or a .npz file with 'keypoints' (T, L, 2, 3).")] = "auto",
    lateral_mm: Annotated[float, typer.Option(help="Mesh keypoints: distance beside the tape's centre line.")] = 40.0,
    unbounded: Annotated[bool, typer.Option("--unbounded", help="Distances to infinite planes, not patches.")
                         ] = False,
    json_out: Annotated[Path | None, typer.Option("--json", help="Write the numbers as JSON.")] = None,
    out: Annotated[Path | None, typer.Option(
        help="Write per-dot, per-frame mesh distances (.npz: frames, labels, distances_mm, mesh_dots_m).")] = None,
) -> None:
    """Compare a track with a mesh sequence (per-dot, per-frame distances) and with plane baselines.

    `spinemocap compare mosh --help`: the MoSh-style fit of a body model to markers.
    """
    from spinemocap.compare.mesh_file import read_mesh_sequence
    from spinemocap.compare.points_file import read_keypoints_npz, read_points_csv
    from spinemocap.compare.track_compare import compare_track, format_comparison
    from spinemocap.io.atomic import write_atomic, write_text_atomic
    from spinemocap.io.track import read_track

    plane_counts = tuple(planes or ())
    if any(n not in (1, 2, 3) for n in plane_counts):
        raise UsageError(f"--planes takes 1, 2 or 3, got {', '.join(map(str, plane_counts))}")
    if mesh is None and not plane_counts:
        raise UsageError("nothing to compare: give --mesh MESHES and/or --planes N")
    from spinemocap.io.outputs import check_distinct, check_output_file

    outputs = {option: path for option, path in (("--json", json_out), ("--out", out)) if path is not None}
    for option, path in outputs.items():
        check_output_file(path, option=option)
    check_distinct(outputs)
    t = read_track(track)
    meshes = read_mesh_sequence(mesh, body_model=body_model) if mesh is not None else None
    points = None
    if register_from not in ("track", "truth"):
        points = read_points_csv(register_from, tuple(t.meta.labels), unit=points_unit)
    kp_choice: object = keypoints
    if keypoints not in ("auto", "mesh", "dots"):
        kp_choice = read_keypoints_npz(keypoints)
    result = compare_track(t, mesh=meshes, truth_session=truth, register_from=register_from,
                           register_points_m=points, reference_frame=reference_frame, planes=plane_counts,
                           keypoints=kp_choice,  # type: ignore[arg-type]
                           lateral_mm=lateral_mm, bounded=not unbounded)
    for line in format_comparison(result):
        typer.echo(line)
    if json_out is not None:
        write_text_atomic(json_out, json.dumps(result.to_dict(), indent=2, allow_nan=True))
        typer.echo(f"wrote {json_out}")
    if out is not None:
        if result.mesh is None:
            raise UsageError("--out writes the mesh comparison: give --mesh")
        c = result.mesh

        def save(tmp: Path) -> None:
            with open(tmp, "wb") as handle:
                np.savez_compressed(handle, frames=c.frames, labels=np.array(c.labels), distances_mm=c.distances_mm,
                                    difference_mm=c.difference_mm, mesh_dots_m=c.mesh_dots_m,
                                    compared_m=c.compared_m, reference_frames=c.reference_frames)

        write_atomic(out, save)
        typer.echo(f"wrote {out}")


def _frame_rows(n_available: int, start: int, stop: int | None, n_frames: int) -> NDArray[np.int64]:
    stop_ = n_available if stop is None else min(stop, n_available)
    if not 0 <= start < stop_:
        raise UsageError(f"no frames in {start}..{stop_} (the sequence has {n_available})")
    if n_frames < 1:
        raise UsageError(f"--frames must be at least 1, got {n_frames}")
    return np.unique(np.rint(np.linspace(start, stop_ - 1, min(n_frames, stop_ - start))).astype(np.int64))


def mosh(
    truth: Annotated[Path | None, typer.Option(
        help="Synthetic session (anny body): markers from its true body surface, the true dots to compare.")] = None,
    track: Annotated[Path | None, typer.Option(
        help="Track file: its error beside the fit's (with --truth), or the dots to compare (without).")] = None,
    markers: Annotated[Path | None, typer.Option(
        help="Marker file (CSV frame,marker,x,y,z; the documented marker set) instead of markers from --truth.")
                       ] = None,
    markers_unit: Annotated[str, typer.Option(help="Unit of the marker file: m, cm or mm.")] = "mm",
    body_model: Annotated[str, typer.Option(
        help="Body model plugin (spinemocap plugins): anny, smplx, or emulation (the old smooth-field stand-in)."
    )] = "anny",
    model_path: Annotated[Path | None, typer.Option(help="Model file or folder for --body-model smplx.")] = None,
    start: Annotated[int, typer.Option(help="First session frame.")] = 0,
    stop: Annotated[int | None, typer.Option(help="Stop before this frame (default: the end).")] = None,
    frames: Annotated[int, typer.Option(help="Fit this many frames, evenly spaced in start..stop.")] = 8,
    noise_mm: Annotated[float, typer.Option(help="Marker noise (σ per axis) for markers from --truth.")] = 1.0,
    soft_tissue_mm: Annotated[float, typer.Option(help="Soft-tissue sliding amplitude of markers from --truth.")
                              ] = 0.0,
    seed: Annotated[int, typer.Option(help="Seed of the marker noise.")] = 0,
    reference_frame: Annotated[int | None, typer.Option(
        help="Session frame the tape is registered on (default: the first fitted frame).")] = None,
    adam_iterations: Annotated[int, typer.Option(help="Adam iterations.")] = 150,
    lbfgs_iterations: Annotated[int, typer.Option(help="L-BFGS iterations after Adam.")] = 30,
    marker_sigma_mm: Annotated[float, typer.Option(help="Marker residual scale of the objective.")] = 5.0,
    json_out: Annotated[Path | None, typer.Option("--json", help="Write the numbers as JSON.")] = None,
) -> None:
    """MoSh-style fit: a body model fitted to torso markers, the tape carried by it, its dot error."""
    from spinemocap.compare.markers import markers_from_ground_truth, read_marker_csv
    from spinemocap.compare.mosh_fit import format_mosh, mosh_experiment
    from spinemocap.evaluation.tracks import ErrorStats, evaluate_track
    from spinemocap.io.atomic import write_text_atomic
    from spinemocap.io.outputs import check_output_file
    from spinemocap.io.track import read_track

    if json_out is not None:
        check_output_file(json_out, option="--json")
    if truth is None and (markers is None or track is None):
        raise UsageError("give --truth SESSION (synthetic), or --markers FILE and --track TRACK (a recording)")
    if min(noise_mm, soft_tissue_mm) < 0 or adam_iterations < 0 or lbfgs_iterations < 0 or marker_sigma_mm <= 0:
        raise UsageError("noise, soft tissue and iterations must not be negative, --marker-sigma-mm positive")
    t = read_track(track) if track is not None else None
    if body_model == "emulation":
        _mosh_emulation(truth, start, stop, frames, noise_mm, soft_tissue_mm, seed, json_out)
        return
    from spinemocap.compare.body_model import load_body_model

    model = load_body_model(body_model, model_path=model_path)
    if truth is not None:
        from spinemocap.io.ground_truth import load_ground_truth

        gt = load_ground_truth(truth)
        if markers is not None:
            observed = read_marker_csv(markers, unit=markers_unit)
            if observed.frames.max() >= gt.n_frames:
                raise UsageError(f"marker frame {int(observed.frames.max())} is beyond the {gt.n_frames} frames")
            keep = observed.frames[_frame_rows(len(observed.frames), 0, None, frames)]
            observed = type(observed)(keep, observed.names,
                                      observed.positions_m[np.searchsorted(observed.frames, keep)], observed.source)
        else:
            rows = _frame_rows(gt.n_frames, start, stop, frames)
            observed = markers_from_ground_truth(truth, noise_mm=noise_mm, soft_tissue_mm=soft_tissue_mm, seed=seed,
                                                 frames=rows)
        compared = np.asarray(gt.dots_m[observed.frames], dtype=float)
        compared_with = "true dots"
        tape = None
        if t is not None:
            ev = evaluate_track(t, truth)
            on = np.isin(ev.frames, observed.frames)
            tape = ErrorStats.of(ev.errors_mm[on][ev.estimated[on]])
    else:
        assert markers is not None and t is not None
        observed = read_marker_csv(markers, unit=markers_unit)
        keep = observed.frames[_frame_rows(len(observed.frames), 0, None, frames)]
        in_track = np.isin(keep, t.frames)
        if not in_track.any():
            raise UsageError("no marker frame is a frame of the track")
        keep = keep[in_track]
        observed = type(observed)(keep, observed.names, observed.positions_m[np.searchsorted(observed.frames, keep)],
                                  observed.source)
        compared = np.asarray(t.positions_m[np.searchsorted(t.frames, keep)], dtype=float)
        compared_with = "tracked dots"
        tape = None
    ref = reference_frame
    if ref is None and truth is None:
        complete = np.flatnonzero(np.all(np.isfinite(compared), axis=(1, 2)))
        if not len(complete):
            raise UsageError("no fitted frame has every tracked dot; choose --reference-frame")
        ref = int(observed.frames[complete[0]])
    result = mosh_experiment(model, observed, compared, reference_frame=ref, compared_with=compared_with, tape=tape,
                             adam_iterations=adam_iterations, lbfgs_iterations=lbfgs_iterations,
                             marker_sigma_mm=marker_sigma_mm)
    for line in format_mosh(result):
        typer.echo(line)
    if json_out is not None:
        write_text_atomic(json_out, json.dumps(result.to_dict(), indent=2, allow_nan=True))
        typer.echo(f"wrote {json_out}")


def _mosh_emulation(truth: Path | None, start: int, stop: int | None, frames: int, noise_mm: float,
                    soft_tissue_mm: float, seed: int, json_out: Path | None) -> None:
    """``--body-model emulation``: the smooth-field stand-in (:mod:`spinemocap.compare.mosh`)."""
    from spinemocap.compare.mesh_file import MeshSequence, mesh_from_ground_truth
    from spinemocap.compare.mosh import mosh_style_baseline
    from spinemocap.io.atomic import write_text_atomic
    from spinemocap.io.ground_truth import load_ground_truth

    if truth is None:
        raise UsageError("--body-model emulation needs --truth SESSION (it uses the capture's own mesh)")
    gt = load_ground_truth(truth)
    mesh = mesh_from_ground_truth(truth)
    rows = _frame_rows(gt.n_frames, start, stop, frames)
    sub = MeshSequence(mesh.vertices_m[rows], mesh.faces, rows, mesh.source)
    result = mosh_style_baseline(sub, np.asarray(gt.dots_m[rows], dtype=float), noise_mm=noise_mm,
                                 soft_tissue_mm=soft_tissue_mm, rate_hz=gt.rate_hz, seed=seed)
    d = result.to_dict()
    typer.echo(f"MoSh-style EMULATION (rigid + degree-{d['degree']} field on the capture's own mesh, not a body "
               f"model): {d['markers']} markers, {d['frames']} frames")
    typer.echo(f"  marker RMS of the fit: {d['marker_fit_rms_mm']:.2f} mm")
    typer.echo(f"  tape dots vs the true dots: mean {d['mean_mm']:.2f}  median {d['median_mm']:.2f}  "
               f"p95 {d['p95_mm']:.2f} mm")
    if json_out is not None:
        write_text_atomic(json_out, json.dumps({"body_model": "emulation", **d}, indent=2, allow_nan=True))
        typer.echo(f"wrote {json_out}")


class _CompareCommand(TyperCommand):
    """``compare TRACK …`` or, when the first argument is ``mosh``, the ``compare mosh`` command."""

    def make_context(self, info_name: str | None, args: list[str], parent: Context | None = None,
                     **extra: Any) -> Context:
        if args and args[0] == "mosh":
            sub = typer.main.get_command(_MOSH_APP)
            return sub.make_context(f"{info_name} mosh", args[1:], parent=parent, **extra)
        return super().make_context(info_name, args, parent=parent, **extra)


_MOSH_APP = typer.Typer(rich_markup_mode=None, pretty_exceptions_enable=False)
_MOSH_APP.command("mosh")(mosh)


def register(app: typer.Typer) -> None:
    app.command("compare", cls=_CompareCommand)(compare)
