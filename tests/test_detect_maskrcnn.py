"""The Mask R-CNN tape detector: tiny models trained from scratch on tiny drawn COCO data (never a download)."""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np
import pytest
from spinemocap_detectors.training_data import (
    decode_segmentation,
    load_samples,
    rle_counts,
    split_groups,
)
from test_detect_drawing import draw_tape

from spinemocap.errors import InputError
from spinemocap.plugin.registry import Registry

torch = pytest.importorskip("torch")
pytest.importorskip("torchvision")


def write_coco(root: Path, n: int, *, rle: bool = False) -> Path:
    """``n`` drawn tapes as a COCO dataset (polygons, or column-major uncompressed RLE)."""
    (root / "images").mkdir(parents=True)
    images, annotations = [], []
    for i in range(n):
        drawn = draw_tape((320, 240), colour=("blue", "black", "pink")[i % 3], seed=i, px_per_mm=0.6,
                          angle_deg=-30 + 60 * i / max(n - 1, 1))
        name = f"img{i:03d}.png"
        cv2.imwrite(str(root / "images" / name), drawn.image[:, :, ::-1])
        if rle:
            flat = drawn.mask.T.ravel()
            edges = np.flatnonzero(np.diff(np.concatenate([[0], flat.astype(np.int8), [0]])))
            runs = np.diff(np.concatenate([[0], edges, [flat.size]])).tolist()
            segmentation: object = {"size": [240, 320], "counts": [r for r in runs if r >= 0]}
        else:
            contours, _ = cv2.findContours(drawn.mask.astype(np.uint8), cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_SIMPLE)
            segmentation = [c.reshape(-1).astype(float).tolist() for c in contours]
        images.append({"id": i, "file_name": name, "width": 320, "height": 240})
        annotations.append({"id": i, "image_id": i, "category_id": 7, "segmentation": segmentation})
    path = root / "annotations.json"
    path.write_text(json.dumps({"images": images, "annotations": annotations,
                                "categories": [{"id": 7, "name": "tape"}, {"id": 8, "name": "ball"}]}))
    return path


def test_coco_polygons_and_rle_give_the_drawn_masks(tmp_path: Path) -> None:
    poly = load_samples([write_coco(tmp_path / "p", 2)], image_size=320)
    rle = load_samples([write_coco(tmp_path / "r", 2, rle=True)], image_size=320)
    truth = draw_tape((320, 240), colour="blue", seed=0, px_per_mm=0.6, angle_deg=-30).mask
    assert np.array_equal(rle[0].mask, truth)
    assert np.count_nonzero(poly[0].mask ^ truth) < 0.05 * truth.sum()  # polygon outline vs pixel mask
    assert rle[1].image.shape == (240, 320, 3)
    train, val = split_groups(poly + rle, 0.25)
    assert len(val) == 1 and len(train) == 3


def test_compressed_rle_strings() -> None:
    # "53T34nLQ1O" is pycocotools' rleToString of [5, 3, 100, 7, 2, 40, 1]
    assert rle_counts("53T34nLQ1O").tolist() == [5, 3, 100, 7, 2, 40, 1]
    mask = decode_segmentation({"size": [2, 3], "counts": [1, 2, 3]}, 2, 3)
    assert mask.tolist() == [[False, True, False], [True, False, False]]  # column-major runs
    with pytest.raises(ValueError, match="cover"):
        decode_segmentation({"size": [2, 3], "counts": [1, 2]}, 2, 3)


def test_coco_file_names_stay_inside_the_dataset(tmp_path: Path) -> None:
    path = write_coco(tmp_path / "d", 1)
    data = json.loads(path.read_text())
    data["images"][0]["file_name"] = "../../etc/passwd"
    path.write_text(json.dumps(data))
    with pytest.raises(InputError, match="not a file inside"):
        load_samples([path], image_size=128)


@pytest.mark.slow
def test_train_tiny_model_from_scratch_resume_and_detect(tmp_path: Path) -> None:
    from typer.testing import CliRunner

    from spinemocap.cli.main import app

    data = write_coco(tmp_path / "coco", 6).parent
    weights = tmp_path / "tape.pt"
    args = ["detector", "train", str(data), "--out", str(weights), "--image-size", "96", "--batch-size", "3",
            "--threads", "1", "--device", "cpu", "-q"]
    first = CliRunner().invoke(app, [*args, "--epochs", "1"])
    assert first.exit_code == 0, first.output
    assert "epoch 1/1" in first.output and "validation IoU" in first.output
    payload = torch.load(weights, weights_only=True)
    assert payload["format"] == "spinemocap-maskrcnn" and payload["config"]["image_size"] == 96
    resumed = CliRunner().invoke(app, [*args, "--epochs", "2", "--resume"])
    assert resumed.exit_code == 0, resumed.output
    assert "epoch 2/2" in resumed.output and "epoch 1/2" not in resumed.output
    checkpoint = torch.load(Path(f"{weights}.checkpoint"), weights_only=True)
    assert checkpoint["epoch"] == 2 and len(checkpoint["history"]) == 2
    detector = Registry.load(load_entry_points=False).tape_detectors.get("maskrcnn").factory(
        weights=str(weights), device="cpu", threads=1)
    mask = detector.detect(draw_tape((320, 240), seed=3).image)
    assert mask.shape == (240, 320) and mask.dtype == bool
    # other data: --resume refuses (its schedule and best IoU belong to the old data); --init-weights goes on
    other = write_coco(tmp_path / "other", 4).parent
    refused = CliRunner().invoke(app, [*args[:2], str(other), *args[3:], "--epochs", "3", "--resume"])
    assert refused.exit_code != 0 and "other training data" in str(refused.exception), refused.output
    tuned = tmp_path / "tuned.pt"
    init = CliRunner().invoke(app, [*args[:2], str(other), "--out", str(tuned), *args[5:], "--epochs", "1",
                                    "--image-size", "320", "--lr", "1e-8", "--init-weights", str(weights)])
    assert init.exit_code == 0, init.output
    tuned_payload = torch.load(tuned, weights_only=True)
    assert tuned_payload["config"]["image_size"] == 96  # the configuration comes with the initial weights
    assert tuned_payload["training"]["init_weights"] == str(weights)
    key = "roi_heads.mask_predictor.mask_fcn_logits.weight"  # lr 1e-8: still the initial weights
    assert torch.allclose(tuned_payload["state_dict"][key], torch.load(weights, weights_only=True)["state_dict"][key],
                          atol=1e-6)


def test_weights_files_are_never_unpickled(tmp_path: Path) -> None:
    from spinemocap_detectors.maskrcnn.detector import MaskRcnnTapeDetector

    evil = tmp_path / "evil.pt"
    torch.save({"format": "spinemocap-maskrcnn", "version": 1, "hook": Path("x")}, evil)  # an arbitrary object
    with pytest.raises(InputError, match="weights only"):
        MaskRcnnTapeDetector(weights=evil)
    other = tmp_path / "other.pt"
    torch.save({"format": "something-else"}, other)
    with pytest.raises(InputError, match="not a spinemocap-maskrcnn"):
        MaskRcnnTapeDetector(weights=other)
    with pytest.raises(InputError, match="not found"):
        MaskRcnnTapeDetector(weights=tmp_path / "missing.pt")


def test_refine_edges_moves_a_coarse_mask_onto_the_tape() -> None:
    from spinemocap_detectors.maskrcnn.detector import refine_mask_edges

    from spinemocap.evaluation.detections import mask_iou

    drawn = draw_tape(colour="blue", seed=2, angle_deg=12.0)
    coarse = cv2.dilate(drawn.mask.astype(np.uint8), np.ones((7, 7), np.uint8))  # 3 px too wide
    coarse = np.roll(coarse, 2, axis=1).astype(bool)  # and shifted
    assert mask_iou(coarse, drawn.mask) < 0.9
    refined = refine_mask_edges(drawn.image, coarse, band_px=4)
    assert mask_iou(refined, drawn.mask) > 0.97


def test_refine_colour_removes_occluders_lying_on_the_tape() -> None:
    from spinemocap_detectors.maskrcnn.detector import refine_mask_colour, refine_mask_edges

    from spinemocap.evaluation.detections import mask_iou

    whole = draw_tape(colour="blue", seed=4).mask  # the same tape without the balls
    drawn = draw_tape(colour="blue", seed=4, occluders=12)  # 30 % of it hidden by shaded skin-coloured balls
    assert 0.25 < 1 - drawn.mask.sum() / whole.sum() < 0.35
    coarse = coarse_of(whole)  # what an occluder-blind network gives
    assert mask_iou(coarse, drawn.mask) < 0.65
    assert mask_iou(refine_mask_edges(drawn.image, coarse, band_px=4), drawn.mask) < 0.75
    assert mask_iou(refine_mask_colour(drawn.image, coarse, band_px=4), drawn.mask) > 0.93
    clean = draw_tape(colour="black", seed=3)
    assert mask_iou(refine_mask_colour(clean.image, coarse_of(clean.mask), band_px=4), clean.mask) > 0.97


def coarse_of(mask: np.ndarray) -> np.ndarray:
    """``mask`` 3 px too wide and shifted by 2 px: like a network mask at full resolution."""
    return np.roll(cv2.dilate(mask.astype(np.uint8), np.ones((7, 7), np.uint8)), 2, axis=1).astype(bool)
