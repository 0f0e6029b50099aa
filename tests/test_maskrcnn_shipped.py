"""The Mask R-CNN weights that ship inside the package: safe loading, masks on renders, fine-tuning."""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np
import pytest
from conftest import RenderCapture

from spinemocap.synth import CaptureInfo

torch = pytest.importorskip("torch")
pytest.importorskip("torchvision")

MAX_BYTES = 20_000_000
MIN_IOU_NETWORK = 0.80  # refine="none", mean over the cameras that see the tape (see docs/benchmarks.md)


def shipped() -> Path:
    from spinemocap_detectors.maskrcnn.model import shipped_weights

    return shipped_weights()


def test_shipped_weights_are_plain_tensors_small_and_fit_their_model() -> None:
    from spinemocap_detectors.maskrcnn.model import load_model, parameter_count

    path = shipped()
    assert path.is_file() and path.stat().st_size <= MAX_BYTES
    payload = torch.load(path, map_location="cpu", weights_only=True)  # no pickled objects
    assert payload["format"] == "spinemocap-maskrcnn"
    floats = [v for v in payload["state_dict"].values() if v.is_floating_point()]
    assert floats and all(v.dtype == torch.float16 for v in floats)
    model, config, training = load_model(path)
    assert config.backbone == "mobilenet_v3" and config.norm == "group"
    assert parameter_count(model) < 6_000_000
    assert all(p.dtype == torch.float32 for p in model.parameters())
    assert training["val_iou"] > 0.5 and "recipe" in training


def _ious(session: Path, refine: str) -> list[float]:
    from spinemocap_detectors.maskrcnn.detector import MaskRcnnTapeDetector

    from spinemocap.api import load_ground_truth, open_session

    detector = MaskRcnnTapeDetector(device="cpu", threads=1, refine=refine)  # the shipped weights
    truth = load_ground_truth(session)
    ious = []
    with open_session(session) as sess:
        for cam, image in zip(sess.camera_names, sess.read_frame(0), strict=True):
            gt = truth.tape_mask(cam, 0)
            if gt.sum() >= 200:
                pred = detector.detect(image)
                assert pred.shape == gt.shape and pred.dtype == bool
                ious.append(float((pred & gt).sum() / (pred | gt).sum()))
    return ious


@pytest.mark.slow
def test_shipped_network_alone_finds_the_tape_of_a_render(capture_small_seed3: CaptureInfo) -> None:
    ious = _ious(capture_small_seed3.session_dir, "none")
    assert len(ious) >= 3
    assert np.mean(ious) >= MIN_IOU_NETWORK, ious


@pytest.mark.slow
def test_shipped_weights_find_black_tape_on_dark_skin(render_capture: RenderCapture) -> None:
    info = render_capture(preset="small", n_frames=1, seed=11, tape_colour="black", skin_tone="fitzpatrick-5")
    ious = _ious(info.session_dir, "none")
    assert len(ious) >= 3 and np.mean(ious) >= MIN_IOU_NETWORK, ious


def write_coco_from_render(session: Path, root: Path) -> Path:
    """Two camera images of frame 0 as a COCO dataset with one polygon per tape piece (as CVAT exports)."""
    from spinemocap.api import load_ground_truth, open_session

    (root / "images").mkdir(parents=True)
    truth = load_ground_truth(session)
    images, annotations = [], []
    with open_session(session) as sess:
        pairs = list(zip(sess.camera_names, sess.read_frame(0), strict=True))
    for i, (cam, image) in enumerate(pairs[2:4]):
        cv2.imwrite(str(root / "images" / f"{cam}.jpg"), image[:, :, ::-1])
        contours, _ = cv2.findContours(truth.tape_mask(cam, 0).astype(np.uint8), cv2.RETR_EXTERNAL,
                                       cv2.CHAIN_APPROX_SIMPLE)
        images.append({"id": i + 1, "file_name": f"{cam}.jpg", "width": image.shape[1], "height": image.shape[0]})
        for c in contours:
            if len(c) >= 3:
                annotations.append({"id": len(annotations) + 1, "image_id": i + 1, "category_id": 1, "iscrowd": 0,
                                    "segmentation": [c.reshape(-1).astype(float).tolist()]})
    path = root / "annotations.json"
    path.write_text(json.dumps({"images": images, "annotations": annotations,
                                "categories": [{"id": 1, "name": "tape"}]}))
    return path


@pytest.mark.slow
def test_fine_tune_the_shipped_weights_on_coco_polygons(capture_small_seed3: CaptureInfo, tmp_path: Path) -> None:
    from typer.testing import CliRunner

    from spinemocap.cli.main import app

    coco = write_coco_from_render(capture_small_seed3.session_dir, tmp_path / "coco")
    out = tmp_path / "tuned.pt"
    result = CliRunner().invoke(app, ["detector", "train", str(coco), "--out", str(out), "--init-weights", "shipped",
                                      "--epochs", "1", "--batch-size", "1", "--val-fraction", "0", "--lr", "1e-4",
                                      "--threads", "1", "--device", "cpu", "-q"])
    assert result.exit_code == 0, result.output
    tuned = torch.load(out, weights_only=True)
    start = torch.load(shipped(), weights_only=True)
    assert tuned["config"] == start["config"]  # the shipped architecture, not --image-size's default
    assert tuned["training"]["init_weights"] == str(shipped())
    key = "roi_heads.mask_predictor.mask_fcn_logits.weight"
    changed = (tuned["state_dict"][key] - start["state_dict"][key].float()).abs().max()
    assert 0 < changed < 0.05  # two small steps away from the shipped weights
