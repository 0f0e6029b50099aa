"""Tape layouts: the built-in kinesio-5cm, the graph derived from the dots, and layout JSON files.

Expected counts for ``kinesio-5cm`` with 9 rows (22 dots), derived by hand from docs/layouts.md#the-built-in-kinesio-5cm:

* MRF graph: 13 transverse (5 two-hole rows × 1 + 4 three-hole rows × 2), 32 longitudinal
  (8 adjacent row pairs × 4: each 2-hole dot to the two nearest 3-hole dots at 23.24 mm),
  17 long (rows r, r+2 with equal x: 4 pairs of 2-hole rows × 2 + 3 pairs of 3-hole rows × 3).
* LP graph: base band [15, 31.47] mm (shortest row neighbour, longest adjacent-row pair);
  n_e = 65 = the paper's ⌊9/2⌋·2 + ⌈9/2⌉ + 8·6 = 61, plus the 4 left–right pairs of the 3-hole
  rows, 30 mm apart, which lie inside the band.
* Neighbour counts (LP edges sharing an endpoint): degrees are 4 (end-row dots), 6 (3-hole dots),
  7 (inner 2-hole dots); counts deg(a) + deg(b) − 2 ∈ {6, 8, 10, 11, 12}: bounds 6..12, the minimum
  at the end rows' transverse edges, the maximum at inner 2-hole rows' transverse edges.
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from spinemocap.errors import LayoutError, PluginError
from spinemocap.io.layout_file import (
    layout_from_json_text,
    layout_to_json,
    read_layout_file,
    resolve_layout,
)
from spinemocap.layout import EDGE_KINDS, EdgeKind, TapeLayout, kinesio_layout
from spinemocap.plugin.registry import Registry

DIAGONAL_MM = math.hypot(7.5, 22.0)  # 2-hole dot to the nearer 3-hole dots: 23.24 mm
FAR_DIAGONAL_MM = math.hypot(22.5, 22.0)  # 2-hole dot to the far 3-hole dot: 31.47 mm


@pytest.fixture(scope="module")
def tape() -> TapeLayout:
    return kinesio_layout()


def edge_labels(layout: TapeLayout, kind: EdgeKind) -> set[tuple[str, ...]]:
    return {tuple(sorted((layout.labels[a], layout.labels[b]))) for a, b in layout.edges_of_kind(kind)}


# --- the built-in kinesio-5cm, 9 rows -------------------------------------------------------------------
def test_kinesio_dots(tape: TapeLayout) -> None:
    assert tape.name == "kinesio-5cm"
    assert tape.n_dots == 22 and tape.n_rows == 9
    assert tape.row_counts() == (2, 3, 2, 3, 2, 3, 2, 3, 2)
    assert tape.labels[:5] == ("R01L", "R01R", "R02L", "R02C", "R02R")
    assert tape.labels[-2:] == ("R09L", "R09R")
    xy = dict(zip(tape.labels, map(tuple, tape.xy_mm), strict=True))
    assert xy["R01L"] == (-7.5, 0.0) and xy["R01R"] == (7.5, 0.0)
    assert xy["R02L"] == (-15.0, 22.0) and xy["R02C"] == (0.0, 22.0) and xy["R02R"] == (15.0, 22.0)
    assert xy["R09R"] == (7.5, 176.0)
    # L is the subject's left, negative x; rows are numbered from the caudal end (y = 0).
    assert all(x < 0 for label, (x, _) in xy.items() if label.endswith("L"))
    np.testing.assert_array_equal(tape.rows, [int(label[1:3]) for label in tape.labels])
    assert tape.dot_diameter_mm == 10.0 and tape.tape_width_mm == 50.0
    assert tape.length_mm == 176.0
    assert not tape.xy_mm.flags.writeable and not tape.edges.flags.writeable


def test_kinesio_mrf_edge_counts(tape: TapeLayout) -> None:
    counts = {kind: len(tape.edges_of_kind(kind)) for kind in EDGE_KINDS}
    assert counts == {"transverse": 13, "longitudinal": 32, "long": 17}
    assert tape.edges.shape == (62, 2) and tape.edge_kinds.shape == (62,)
    assert len({tuple(sorted(e)) for e in tape.edges.tolist()}) == 62  # no duplicate edges


def test_kinesio_mrf_edges_and_lengths(tape: TapeLayout) -> None:
    assert {("R01L", "R01R"), ("R02C", "R02L"), ("R02C", "R02R")} <= edge_labels(tape, "transverse")
    assert ("R02L", "R02R") not in edge_labels(tape, "transverse")  # only neighbours within a row
    # Row 1 → row 2: each 2-hole dot to its two nearest 3-hole dots, never to the far one.
    row12 = {e for e in edge_labels(tape, "longitudinal") if e[0][:3] == "R01" or e[1][:3] == "R01"}
    assert row12 == {("R01L", "R02L"), ("R01L", "R02C"), ("R01R", "R02C"), ("R01R", "R02R")}
    assert {("R01L", "R03L"), ("R02C", "R04C"), ("R07R", "R09R")} <= edge_labels(tape, "long")
    lengths = {kind: np.unique(np.round(tape.edge_lengths_mm[tape.edge_kinds == k], 9))
               for k, kind in enumerate(EDGE_KINDS)}
    np.testing.assert_allclose(lengths["transverse"], [15.0])
    np.testing.assert_allclose(lengths["longitudinal"], [DIAGONAL_MM])
    np.testing.assert_allclose(lengths["long"], [44.0])


def test_kinesio_lp_graph(tape: TapeLayout) -> None:
    lo, hi = tape.base_band_mm
    assert lo == pytest.approx(15.0) and hi == pytest.approx(FAR_DIAGONAL_MM)
    assert tape.n_e == 65
    assert tape.paper_n_e() == 61 == (9 // 2) * 2 + math.ceil(9 / 2) + 8 * 6
    lp = {tuple(sorted((tape.labels[a], tape.labels[b]))) for a, b in tape.lp_edges}
    extra = {e for e in lp if e[0][:3] == e[1][:3] and np.linalg.norm(
        tape.xy_mm[tape.index(e[0])] - tape.xy_mm[tape.index(e[1])]) > 20}
    # The 4 extra edges beyond the paper's 61: left–right pairs of the 3-hole rows, 30 mm < 31.47 mm.
    assert extra == {(f"R{r:02d}L", f"R{r:02d}R") for r in (2, 4, 6, 8)}
    d = np.linalg.norm(tape.xy_mm[tape.lp_edges[:, 0]] - tape.xy_mm[tape.lp_edges[:, 1]], axis=1)
    assert np.all((d >= lo - 1e-9) & (d <= hi + 1e-9))
    assert not lp & {("R01L", "R03L")}  # rows two apart (44 mm) are outside the band


def test_kinesio_neighbour_bounds(tape: TapeLayout) -> None:
    counts = dict(zip(map(tuple, tape.lp_edges.tolist()), tape.lp_neighbour_counts.tolist(), strict=True))
    assert sorted(set(counts.values())) == [6, 8, 10, 11, 12]
    assert tape.lp_neighbour_bounds == (6, 12)

    def count(a: str, b: str) -> int:
        i, j = sorted((tape.index(a), tape.index(b)))
        return counts[(i, j)]

    assert count("R01L", "R01R") == 6 and count("R09L", "R09R") == 6  # end rows: 4 + 4 − 2
    assert count("R01L", "R02C") == 8  # end row → 3-hole row: 4 + 6 − 2
    assert count("R02L", "R02R") == 10  # 6 + 6 − 2
    assert count("R02C", "R03L") == 11  # 6 + 7 − 2
    assert count("R03L", "R03R") == 12  # inner 2-hole row: 7 + 7 − 2


def test_kinesio_band(tape: TapeLayout) -> None:
    lo, hi = tape.edge_band_mm
    assert tape.stretch == 0.25
    assert lo == pytest.approx(15.0 * 0.75) and hi == pytest.approx(FAR_DIAGONAL_MM * 1.25)
    info = tape.describe()
    assert info["edges"] == {"transverse": 13, "longitudinal": 32, "long": 17}
    assert info["lp_edges_n_e"] == 65 and info["lp_neighbour_bounds"] == [6, 12]
    assert info["edge_band_mm"] == [11.25, 39.335]


# --- other row counts ------------------------------------------------------------------------------------
@pytest.mark.parametrize("rows", [3, 5, 7, 11, 13, 21])
def test_kinesio_other_row_counts(rows: int) -> None:
    tape = kinesio_layout(rows)
    n_two, n_three = (rows + 1) // 2, (rows - 1) // 2
    assert tape.n_rows == rows and tape.n_dots == 2 * n_two + 3 * n_three
    counts = {kind: len(tape.edges_of_kind(kind)) for kind in EDGE_KINDS}
    assert counts == {
        "transverse": n_two + 2 * n_three,
        "longitudinal": 4 * (rows - 1),
        "long": 2 * (n_two - 1) + 3 * (n_three - 1),
    }
    assert tape.paper_n_e() == n_two + 2 * n_three + 6 * (rows - 1)
    assert tape.n_e == tape.paper_n_e() + n_three
    assert tape.lp_neighbour_bounds == ((6, 10) if rows == 3 else (6, 12))


def test_kinesio_row_count_errors_and_three_digit_labels() -> None:
    for rows in (1, 2, 4, 10, -3, 1001):
        with pytest.raises(LayoutError, match="kinesio-5cm"):
            kinesio_layout(rows)
    tape = kinesio_layout(101)
    assert tape.labels[0] == "R001L" and tape.labels[-1] == "R101R"


def test_index_unknown_label(tape: TapeLayout) -> None:
    assert tape.index("R02C") == 3
    with pytest.raises(LayoutError, match="no dot 'R99X'"):
        tape.index("R99X")


# --- layout JSON files -------------------------------------------------------------------------------------
def layout_doc(**overrides: Any) -> dict[str, Any]:
    doc: dict[str, Any] = {
        "name": "my-tape", "units": "mm", "dot_diameter": 10, "tape_width": 50,
        "dots": [{"label": "R01L", "x": -7.5, "y": 0.0}, {"label": "R01R", "x": 7.5, "y": 0.0},
                 {"label": "R02L", "x": -7.5, "y": 22.0}, {"label": "R02R", "x": 7.5, "y": 22.0}],
    }
    doc.update(overrides)
    return doc


def test_json_round_trip(tape: TapeLayout) -> None:
    back = layout_from_json_text(layout_to_json(tape))
    assert back.labels == tape.labels and back.name == tape.name
    np.testing.assert_array_equal(back.xy_mm, tape.xy_mm)
    np.testing.assert_array_equal(back.edges, tape.edges)
    assert (back.dot_diameter_mm, back.tape_width_mm, back.stretch) == (10.0, 50.0, 0.25)


def test_json_units_scale_to_mm() -> None:
    doc = layout_doc(units="cm", dot_diameter=1, tape_width=5,
                     dots=[{"label": "a", "x": -0.75, "y": 0}, {"label": "b", "x": 0.75, "y": 2.2}])
    layout = layout_from_json_text(json.dumps(doc))
    np.testing.assert_allclose(layout.xy_mm, [[-7.5, 0.0], [7.5, 22.0]])
    assert layout.dot_diameter_mm == 10.0 and layout.tape_width_mm == 50.0
    doc_m = layout_doc(units="m", dot_diameter=0.01, tape_width=0.05, stretch=0.1,
                       dots=[{"label": "a", "x": 0, "y": 0}, {"label": "b", "x": 0, "y": 0.022}])
    layout_m = layout_from_json_text(json.dumps(doc_m))
    assert layout_m.xy_mm[1, 1] == pytest.approx(22.0) and layout_m.stretch == 0.1


def test_read_layout_file(tmp_path: Path) -> None:
    path = tmp_path / "tape.json"
    path.write_text(json.dumps(layout_doc()), encoding="utf-8")
    layout = read_layout_file(path)
    assert layout.n_dots == 4 and layout.n_rows == 2
    assert layout.n_e == 6  # 2 transverse (15 mm) + 4 adjacent-row pairs (22 and 23.6 mm)


BAD_LAYOUTS: dict[str, tuple[Any, str]] = {
    "duplicate labels": (layout_doc(dots=[{"label": "a", "x": 0, "y": 0}, {"label": "a", "x": 0, "y": 20}]),
                         "duplicate dot label 'a'"),
    "fewer than two rows": (layout_doc(dots=[{"label": "a", "x": -20, "y": 0}, {"label": "b", "x": 20, "y": 0.2}]),
                            "at least two rows"),
    "overlapping dots": (layout_doc(dots=[{"label": "a", "x": 0, "y": 0}, {"label": "b", "x": 4, "y": 20},
                                          {"label": "c", "x": 4, "y": 25}]),
                         "dots 'b' and 'c' overlap (5.00 mm apart, dot diameter 10.0 mm)"),
    "unknown units": (layout_doc(units="inch"), "unknown units 'inch'; choose one of: mm, cm, m"),
    "units not a string": (layout_doc(units=3), "units"),
    "one dot": (layout_doc(dots=[{"label": "a", "x": 0, "y": 0}]), "dots"),
    "missing field": ({k: v for k, v in layout_doc().items() if k != "tape_width"}, "tape_width: Field required"),
    "extra field": (layout_doc(colour="blue"), "colour: Extra inputs are not permitted"),
    "extra dot field": (layout_doc(dots=[{"label": "a", "x": 0, "y": 0, "z": 1}, {"label": "b", "x": 0, "y": 20}]),
                        "dots.0.z"),
    "string coordinate": (layout_doc(dots=[{"label": "a", "x": "0", "y": 0}, {"label": "b", "x": 0, "y": 20}]),
                          "dots.0.x"),
    "negative diameter": (layout_doc(dot_diameter=-1), "dot_diameter"),
    "stretch too large": (layout_doc(stretch=1.5), "stretch"),
    "empty label": (layout_doc(dots=[{"label": "", "x": 0, "y": 0}, {"label": "b", "x": 0, "y": 20}]),
                    "dots.0.label"),
    "not an object": ([1, 2, 3], "(top level)"),
    "huge coordinate": (layout_doc(dots=[{"label": "a", "x": 0, "y": 0}, {"label": "b", "x": 1e308, "y": 20}]),
                        "within ±1e+06 mm"),
}


@pytest.mark.parametrize("case", sorted(BAD_LAYOUTS))
def test_bad_layout_json(tmp_path: Path, case: str) -> None:
    doc, fragment = BAD_LAYOUTS[case]
    path = tmp_path / "tape.json"
    path.write_text(json.dumps(doc), encoding="utf-8")
    with pytest.raises(LayoutError) as info:
        read_layout_file(path)
    message = str(info.value)
    assert message.startswith(f"{path}: ") and "\n" not in message, message
    assert fragment in message, message
    assert info.value.exit_code == 5


def test_bad_layout_text_and_files(tmp_path: Path) -> None:
    for text, fragment in (("{", "not valid JSON"), ("", "not valid JSON"), ("[" * 100_000, "not valid JSON"),
                           ('{"name": "x", "units": "mm", "dot_diameter": NaN, "tape_width": 50, '
                            '"dots": [{"label": "a", "x": 0, "y": 0}, {"label": "b", "x": 0, "y": 20}]}',
                            "dot_diameter")):
        with pytest.raises(LayoutError) as info:
            layout_from_json_text(text, source="t.json")
        assert fragment in str(info.value) and str(info.value).startswith("t.json: ")
    latin = tmp_path / "latin.json"
    latin.write_bytes('{"name": "Ä"}'.encode("latin-1"))
    with pytest.raises(LayoutError, match="not UTF-8"):
        read_layout_file(latin)
    with pytest.raises(LayoutError, match="cannot read"):
        read_layout_file(tmp_path / "missing.json")


def test_layout_constructor_checks() -> None:
    xy = np.array([[0.0, 0.0], [0.0, 20.0]])
    with pytest.raises(LayoutError, match="no dots"):
        TapeLayout("t", (), np.zeros((0, 2)), 10, 50)
    with pytest.raises(LayoutError, match="finite"):
        TapeLayout("t", ("a", "b"), np.array([[0.0, np.nan], [0.0, 20.0]]), 10, 50)
    with pytest.raises(LayoutError, match="tape_width must be a positive number"):
        TapeLayout("t", ("a", "b"), xy, 10, 0)
    with pytest.raises(LayoutError, match="stretch"):
        TapeLayout("t", ("a", "b"), xy, 10, 50, stretch=-0.1)
    with pytest.raises(ValueError, match=r"shape \(3, 2\)"):
        TapeLayout("t", ("a", "b", "c"), xy, 10, 50)


# --- resolving a layout by name or by path -----------------------------------------------------------------
def test_resolve_layout(tmp_path: Path) -> None:
    registry = Registry.load(load_entry_points=False)
    assert resolve_layout("kinesio-5cm", layouts=registry.layouts).n_dots == 22
    assert resolve_layout("kinesio-5cm", rows=5, layouts=registry.layouts).n_dots == 12
    with pytest.raises(PluginError, match="unknown layout 'kinesio-9cm'; choose one of: kinesio-5cm"):
        resolve_layout("kinesio-9cm", layouts=registry.layouts)
    path = tmp_path / "t.json"
    path.write_text(json.dumps(layout_doc()), encoding="utf-8")
    assert resolve_layout(str(path), layouts=registry.layouts).name == "my-tape"
    with pytest.raises(LayoutError, match="row count applies to named layouts"):
        resolve_layout(str(path), rows=5, layouts=registry.layouts)
    with pytest.raises(LayoutError, match="cannot read"):
        resolve_layout(str(tmp_path / "nope.json"), layouts=registry.layouts)
