"""Building the torchvision Mask R-CNN and reading/writing its weights files (no pickles).

Backbones:

``mobilenet_v3`` (default)
    MobileNetV3-Large features with an FPN over its stride-8, 16 and 32 stages (96 channels) and
    light heads (box MLP 256, mask head 4 × 96 channels): about 7 M parameters instead of 44 M, for
    CPUs; from scratch (BatchNorm) or, with an allowed download, from ImageNet weights.
``resnet50``
    torchvision's ``maskrcnn_resnet50_fpn`` as in the paper; with an allowed download it starts
    from the COCO-trained model and replaces the box and mask predictors for one class (tape).

Weights files are ``torch.save`` dictionaries of plain values and tensors::

    {"format": "spinemocap-maskrcnn", "version": 1, "config": {...ModelConfig...},
     "state_dict": {...}, "training": {...summary...}}

and are read with ``torch.load(..., weights_only=True)``.
"""

from __future__ import annotations

import pickle
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any, Literal

import torch
from torch import nn

from spinemocap.api import InputError, PluginError, atomic_path

FORMAT_NAME = "spinemocap-maskrcnn"
FORMAT_VERSION = 1
SHIPPED_WEIGHTS = "tape_mobilenet_v3_384.pt"
Backbone = Literal["mobilenet_v3", "resnet50"]


@dataclass(frozen=True, slots=True)
class ModelConfig:
    """Architecture and input size of a tape Mask R-CNN.

    backbone : ``mobilenet_v3`` or ``resnet50``
    image_size : images are resized so their long side has this many pixels
    anchor_sizes : RPN anchor sizes (px at ``image_size``), spread over the 4 FPN levels
        (``anchor_sizes[i::4]`` on level i, smallest on the finest)
    aspect_ratios : anchor height/width ratios (tape strips are long: up to 8 either way)
    fpn_channels : feature channels of the FPN and the heads (MobileNet backbone)
    norm : ``batch`` (BatchNorm, torchvision's default) or ``group`` (GroupNorm with 8 groups in the
        backbone, the FPN and the mask head: independent of the batch size, steadier from scratch
        with batches of a few images; MobileNet backbone)
    box_head_size : width of the box head's two fully connected layers (MobileNet backbone)
    mask_layers : convolutions of the mask head (MobileNet backbone)
    """

    backbone: Backbone = "mobilenet_v3"
    image_size: int = 640
    anchor_sizes: tuple[int, ...] = (16, 32, 64, 128, 24, 48, 96, 192)
    aspect_ratios: tuple[float, ...] = (0.125, 0.25, 0.5, 1.0, 2.0, 4.0, 8.0)
    fpn_channels: int = 96
    norm: Literal["batch", "group"] = "batch"
    box_head_size: int = 256
    mask_layers: int = 4
    extra: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        if self.backbone not in ("mobilenet_v3", "resnet50"):
            raise ValueError(f"backbone must be mobilenet_v3 or resnet50, got {self.backbone!r}")
        if not 64 <= self.image_size <= 4096:
            raise ValueError(f"image_size must be 64..4096, got {self.image_size}")
        if self.norm not in ("batch", "group"):
            raise ValueError(f"norm must be batch or group, got {self.norm!r}")
        if self.norm == "group" and self.fpn_channels % 8:
            raise ValueError(f"norm 'group' needs fpn_channels divisible by 8, got {self.fpn_channels}")
        if self.box_head_size < 8 or not 1 <= self.mask_layers <= 8:
            raise ValueError("box_head_size must be ≥ 8 and mask_layers 1..8")

    def to_dict(self) -> dict[str, Any]:
        data = asdict(self)
        data["anchor_sizes"] = list(self.anchor_sizes)
        data["aspect_ratios"] = list(self.aspect_ratios)
        return data

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> ModelConfig:
        try:
            return cls(backbone=data["backbone"], image_size=int(data["image_size"]),
                       anchor_sizes=tuple(int(v) for v in data["anchor_sizes"]),
                       aspect_ratios=tuple(float(v) for v in data["aspect_ratios"]),
                       fpn_channels=int(data.get("fpn_channels", 96)),
                       norm=str(data.get("norm", "batch")),  # type: ignore[arg-type]
                       box_head_size=int(data.get("box_head_size", 256)),
                       mask_layers=int(data.get("mask_layers", 4)),
                       extra=dict(data.get("extra", {})))
        except (KeyError, TypeError, ValueError) as exc:
            raise InputError(f"bad Mask R-CNN config in weights file: {exc}") from None


def build_model(config: ModelConfig, *, pretrained: bool = False) -> nn.Module:
    """A two-class (background, tape) Mask R-CNN. ``pretrained`` downloads torchvision weights."""
    from torchvision.models.detection import MaskRCNN, maskrcnn_resnet50_fpn
    from torchvision.models.detection.anchor_utils import AnchorGenerator
    from torchvision.models.detection.faster_rcnn import FastRCNNPredictor
    from torchvision.models.detection.mask_rcnn import MaskRCNNPredictor
    from torchvision.ops import MultiScaleRoIAlign

    size = config.image_size
    transform = {"min_size": 2 * size, "max_size": size}  # scale = size / long side
    if config.backbone == "resnet50":
        model = maskrcnn_resnet50_fpn(weights="DEFAULT" if pretrained else None, weights_backbone=None,
                                      **transform)
        in_features = model.roi_heads.box_predictor.cls_score.in_features
        model.roi_heads.box_predictor = FastRCNNPredictor(in_features, 2)
        model.roi_heads.mask_predictor = MaskRCNNPredictor(256, 256, 2)
        return model
    from torchvision.models import MobileNet_V3_Large_Weights, mobilenet_v3_large
    from torchvision.models.detection.backbone_utils import BackboneWithFPN
    from torchvision.models.detection.faster_rcnn import TwoMLPHead
    from torchvision.models.detection.mask_rcnn import MaskRCNNHeads
    from torchvision.models.detection.rpn import RPNHead
    from torchvision.ops import misc as misc_nn_ops
    from torchvision.ops.feature_pyramid_network import LastLevelMaxPool

    channels = config.fpn_channels
    group = config.norm == "group"
    if pretrained and group:
        raise ValueError("pretrained MobileNet weights need norm 'batch'")
    backbone_norm = misc_nn_ops.FrozenBatchNorm2d if pretrained else (_group_norm if group else nn.BatchNorm2d)
    features = mobilenet_v3_large(
        weights=MobileNet_V3_Large_Weights.IMAGENET1K_V1 if pretrained else None, norm_layer=backbone_norm,
    ).features
    # stage outputs at strides 8, 16, 32 (blocks 6, 12, 16: 40, 112, 960 channels) + a pooled level
    backbone = BackboneWithFPN(features, return_layers={"6": "0", "12": "1", "16": "2"},
                               in_channels_list=[40, 112, 960], out_channels=channels,
                               extra_blocks=LastLevelMaxPool(), norm_layer=_group_norm if group else None)
    levels = ["0", "1", "2"]
    sizes = tuple(tuple(config.anchor_sizes[i::4]) or (config.anchor_sizes[-1],) for i in range(4))
    n = min(len(level) for level in sizes)
    sizes = tuple(level[:n] for level in sizes)
    anchors = AnchorGenerator(sizes, (tuple(config.aspect_ratios),) * len(sizes))
    return MaskRCNN(
        backbone, num_classes=None, rpn_anchor_generator=anchors,
        rpn_head=RPNHead(channels, anchors.num_anchors_per_location()[0]),
        box_roi_pool=MultiScaleRoIAlign(levels, output_size=7, sampling_ratio=2),
        box_head=TwoMLPHead(channels * 49, config.box_head_size),
        box_predictor=FastRCNNPredictor(config.box_head_size, 2),
        mask_roi_pool=MultiScaleRoIAlign(levels, output_size=14, sampling_ratio=2),
        mask_head=MaskRCNNHeads(channels, (channels,) * config.mask_layers, 1,
                                norm_layer=_group_norm if group else None), mask_predictor=MaskRCNNPredictor(channels, channels, 2),
        rpn_pre_nms_top_n_train=1000, rpn_post_nms_top_n_train=500, rpn_pre_nms_top_n_test=500,
        rpn_post_nms_top_n_test=100, box_batch_size_per_image=128, box_detections_per_img=10,
        rpn_score_thresh=0.0, **transform,
    )


def _group_norm(channels: int) -> nn.Module:
    """GroupNorm with 8 groups (every MobileNetV3-Large width is a multiple of 8)."""
    return nn.GroupNorm(8, channels)


def parameter_count(model: nn.Module) -> int:
    """Number of parameters (weights and biases; not the norm layers' running statistics)."""
    return sum(p.numel() for p in model.parameters())


def shipped_weights() -> Path:
    """The weights file that ships inside the package (trained on the test bed's renders,
    ``benchmarks/train_maskrcnn.py``; docs/detection.md#shipped-mask-r-cnn-weights)."""
    return Path(__file__).with_name("weights") / SHIPPED_WEIGHTS


def save_weights(path: str | Path, model: nn.Module, config: ModelConfig, training: dict[str, Any], *,
                 half: bool = False) -> Path:
    """Write a weights file atomically (plain values and tensors only); ``half`` stores the floating
    tensors as float16 (half the size; they are read back as float32)."""
    state = {k: v.detach().cpu() for k, v in model.state_dict().items()}
    if half:
        state = {k: v.half() if v.is_floating_point() else v for k, v in state.items()}
    payload = {"format": FORMAT_NAME, "version": FORMAT_VERSION, "config": config.to_dict(),
               "state_dict": state, "training": training}
    with atomic_path(path) as tmp:
        torch.save(payload, tmp)
    return Path(path)


def load_payload(path: str | Path, *, what: str = "weights file") -> dict[str, Any]:
    """``torch.load(path, weights_only=True)`` with errors that name the file."""
    path = Path(path)
    if not path.is_file():
        raise InputError(f"{what} not found", path=path)
    try:
        payload = torch.load(path, map_location="cpu", weights_only=True)
    except pickle.UnpicklingError as exc:
        reason = next((line.strip() for line in str(exc).splitlines() if "Unsupported global" in line),
                      "not plain tensors and values")
        raise InputError(f"refused to load {what} (torch.load, weights only): {reason}", path=path) from None
    except (RuntimeError, ValueError, EOFError, OSError) as exc:
        first = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
        raise InputError(f"cannot read {what} (torch.load, weights only): {first}", path=path) from None
    if not isinstance(payload, dict) or payload.get("format") != FORMAT_NAME:
        raise InputError(f"not a {FORMAT_NAME} {what}", path=path)
    if payload.get("version") != FORMAT_VERSION:
        raise InputError(f"unsupported {FORMAT_NAME} version {payload.get('version')!r}", path=path)
    return payload


def load_model(path: str | Path) -> tuple[nn.Module, ModelConfig, dict[str, Any]]:
    """The model, its config and its training summary from a weights file."""
    payload = load_payload(path)
    config = ModelConfig.from_dict(payload.get("config", {}))
    model = build_model(config, pretrained=False)
    try:
        state = {k: v.float() if v.is_floating_point() else v for k, v in payload["state_dict"].items()}
        model.load_state_dict(state)
    except (KeyError, RuntimeError, AttributeError) as exc:
        raise InputError(f"weights do not fit the {config.backbone} model: {str(exc)[:300]}", path=path) from None
    return model, config, dict(payload.get("training", {}))


def pick_device(device: str) -> torch.device:
    """``auto`` → CUDA when available, else CPU; ``cuda`` without a GPU is an error."""
    if device == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    if device.startswith("cuda") and not torch.cuda.is_available():
        raise PluginError("device 'cuda' asked for, but torch sees no CUDA GPU")
    try:
        return torch.device(device)
    except RuntimeError as exc:
        raise PluginError(f"bad device {device!r}: {exc}") from None
