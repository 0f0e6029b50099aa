"""``spinemocap compare TRACK``: against a mesh sequence (SMPL/MoSh fits, synthetic meshes) and planes."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Annotated

import numpy as np
import typer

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
    """Compare a track with a mesh sequence (per-dot, per-frame distances) and with plane baselines."""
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


def register(app: typer.Typer) -> None:
    app.command("compare")(compare)
