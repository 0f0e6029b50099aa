"""The built-in MRF variants ``pbp`` (the paper's particle BP) and ``fast`` (continuous).

Both run the core fit (:func:`spinemocap.api.fit_tape`: template with the row-offset search,
MRF1, MRF2, sanity checks, labels) on the same energies; they differ only in the optimisers:

* ``pbp`` — MRF1 and MRF2 by max-product particle belief propagation (MRF1: slice sampling,
  mobility and k-nearest-point proposals; MRF2: slice sampling and blob rays, with mobility and
  k-nearest points as ``mrf2`` options — the ``paper`` method turns them on); robust to a start
  that is off by a dot, slow (≈ 0.1–0.5 s);
* ``fast`` — MRF1 and MRF2 by Levenberg–Marquardt with robust nearest-point / nearest-blob
  assignment; needs a correct start (which the row-offset search provides), a few ms per stage,
  and warm-starts from the previous frame in temporal mode (rigid ICP of the previous fit).
"""

from __future__ import annotations

from typing import Any

from spinemocap.api import (
    Optimisers,
    TapeFitter,
    VariantParams,
    from_options,
    mrf1_continuous,
    mrf1_particle_bp,
    mrf2_continuous,
    mrf2_particle_bp,
)

PBP = Optimisers(mrf1=mrf1_particle_bp, mrf2=mrf2_particle_bp)
FAST = Optimisers(mrf1=mrf1_continuous, mrf2=mrf2_continuous)


def make_pbp(**options: Any) -> TapeFitter:
    """``pbp`` factory; options: nested tables ``template``, ``mrf1``, ``mrf2`` (see :class:`VariantParams`)."""
    return TapeFitter("pbp", from_options(VariantParams, options, where="mrf_options"), PBP)


def make_fast(**options: Any) -> TapeFitter:
    """``fast`` factory; options as for :func:`make_pbp`."""
    return TapeFitter("fast", from_options(VariantParams, options, where="mrf_options"), FAST)
