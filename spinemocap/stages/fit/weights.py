"""The weights of the two MRF energies, in one place (formulas: ``docs/model_fitting.md``).

:class:`Mrf1Weights` weigh the template-alignment energy over the 3D candidate cloud (MRF1),
:class:`Mrf2Weights` the image-refinement energy over all cameras (MRF2). Both validate on
construction; options from a config arrive as the ``weights`` table of ``mrf1`` / ``mrf2``.
"""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True, slots=True)
class Mrf1Weights:
    """Weights of the MRF1 energy (mm units; see the module docstring for the formula).

    Attributes
    ----------
    theta1 : local-distance term ``(‖p‖ − d_st)²``. Default 0.5.
    theta2 : normal term ``⟨p, n_st⟩²``. Default 0.5.
    theta3 : minimum-distance barrier. Default 1.0.
    theta4 : target-length term ``(‖p‖ − L*_st)²``. Default 0.5: it keeps rows without feasible
        points rigid with their neighbours (0.05 let an extrapolated end row slide a dot sideways).
    unary_weight : weight of the distance-to-``F`` unary. Default 1.0.
    truncation_mm : unary truncation ``τ``. Default 6.0 (under half the closest dot spacing).
    min_distance_mm : barrier distance ``d_min``; None = the layout's dot diameter.
    barrier_scale_mm : barrier length scale ``λ``. Default 1.0.
    transverse_stretch, longitudinal_stretch : nominal stretch of the target lengths (0 = layout).
    theta_hand : handedness of transverse edges, ``max(0, ⟨p, h_st⟩)²`` with ``h_st`` the template's
        across direction signed so that a row's dots keep their left-to-right order (not in the
        paper: every other term is invariant to mirroring the tape left–right, and particle BP's
        mobility proposals found that mirror image in 1 of 20 occluded frames). Default 1.
    theta_stretch : smoothness of the local stretch ``(d_s − d_t)²`` along every edge (not in the
        paper: without it an unobserved dot's ``d`` is free and only ``Θ4`` holds its edges).
        Default 100.
    """

    theta1: float = 0.5
    theta2: float = 0.5
    theta3: float = 1.0
    theta4: float = 0.5
    unary_weight: float = 1.0
    truncation_mm: float = 6.0
    min_distance_mm: float | None = None
    barrier_scale_mm: float = 1.0
    transverse_stretch: float = 0.0
    longitudinal_stretch: float = 0.0
    theta_stretch: float = 100.0
    theta_hand: float = 1.0

    def __post_init__(self) -> None:
        for name in ("theta1", "theta2", "theta3", "theta4", "unary_weight", "theta_stretch", "theta_hand"):
            if not getattr(self, name) >= 0:
                raise ValueError(f"{name} must be ≥ 0, got {getattr(self, name)}")
        if not self.truncation_mm > 0 or not self.barrier_scale_mm > 0:
            raise ValueError("truncation_mm and barrier_scale_mm must be positive")


@dataclass(frozen=True, slots=True)
class Mrf2Weights:
    """Weights of the MRF2 energy (see the module docstring).

    image_weight : ``θ_I``, image unary per camera. Default 2.0.
    blob_weight : ``θ_b``, blob reprojection (px²). Default 1.0.
    blob_huber_px : Huber threshold. Default 1.5.
    blob_score_power : each blob's term is weighted by its detector quality score (``Dots2D.score``,
        1 = a clean whole hole) to this power. Default 12 (on the `heavy` benchmark, blobs scoring
        < 0.9 — mostly holes cut by an occluder — were off by 0.6–0.95 px, the others by 0.1 px).
    gate_fraction : blob gate as a fraction of the closest dot spacing (in px at the dot). Default 0.35.
    theta5 : midpoint term. Default 0.5.  theta6 : normal. Default 0.1.
    theta7 : direction. Default 0.1.  theta8 : target (local) length. Default 0.2.
    max_view_angle_deg : cameras farther than this from a dot's normal do not count. Default 80.
    measured_views : blobs (cameras) a dot needs to be measured (docs/model_fitting.md#measured-dots).
        Default 2.
    measured_residual_ratio : a dot is measured when its blobs' triangulation has a
        dof-normalised reprojection residual at most this times the frame's median one. Default 3;
        0 = no dot is measured (the flat-tape geometry everywhere, as before issue 15).
    measured_floor_px : floor of that median: the blob-centre noise of real images (rendered blobs
        agree to ~0.02 px, so without a floor a hole on a slope, 0.3 px off, would not count). Default 0.25.
    relief_window_mm : θ6's target on an edge is the median step along the normal of the measured
        edges of its class within this distance along the tape. Default 40 (± two rows of
        ``kinesio-5cm``); 0 = the flat tape (target 0).
    measured_prior_scale : scale of the shape terms θ5–θ8 on edges between two measured dots.
        Default 1.
    coverage_weighting : a blob much smaller than its hole's predicted image (a hole partly hidden
        by the back's relief, cut by an occluder or the tape's edge) weighs less, by the bias its
        centroid can have (:mod:`spinemocap.stages.fit.coverage`), in the blob term and in the
        measured dots' triangulation, where the dot's normal is trusted. Default True.
    """

    image_weight: float = 2.0
    blob_weight: float = 1.0
    blob_huber_px: float = 1.5
    blob_score_power: float = 12.0
    gate_fraction: float = 0.35
    theta5: float = 0.5
    theta6: float = 0.1
    theta7: float = 0.1
    theta8: float = 0.2
    max_view_angle_deg: float = 80.0
    measured_views: int = 2
    measured_residual_ratio: float = 3.0
    measured_floor_px: float = 0.25
    relief_window_mm: float = 100.0
    measured_prior_scale: float = 1.0
    coverage_weighting: bool = True

    def __post_init__(self) -> None:
        for name in ("image_weight", "blob_weight", "theta5", "theta6", "theta7", "theta8"):
            if not getattr(self, name) >= 0:
                raise ValueError(f"{name} must be ≥ 0, got {getattr(self, name)}")
        if not 0.0 <= self.measured_prior_scale <= 1.0:
            raise ValueError(f"measured_prior_scale must be in [0, 1], got {self.measured_prior_scale}")
        if self.measured_views < 2:
            raise ValueError(f"measured_views must be ≥ 2, got {self.measured_views}")
        if not (self.measured_residual_ratio >= 0 and self.measured_floor_px > 0):
            raise ValueError("measured_residual_ratio must be ≥ 0 and measured_floor_px positive")
        if not (self.blob_huber_px > 0 and self.gate_fraction > 0):
            raise ValueError("blob_huber_px and gate_fraction must be positive")
