"""Registers the built-in MRF variants ``pbp`` (reference) and ``fast``."""

from __future__ import annotations

from spinemocap.api import MrfPlugin, MrfVariant, hookimpl


def _make_pbp(**options: object) -> MrfVariant:
    from spinemocap_mrf.variants import make_pbp

    return make_pbp(**options)


def _make_fast(**options: object) -> MrfVariant:
    from spinemocap_mrf.variants import make_fast

    return make_fast(**options)


@hookimpl
def spinemocap_mrf_variants() -> list[MrfPlugin]:
    return [
        MrfPlugin(
            name="pbp",
            factory=_make_pbp,
            description="reference: template search, MRF1 + MRF2 by particle max-product belief propagation "
                        "(MRF1: slice sampling, mobility, k nearest points; MRF2: slice sampling, blob rays, "
                        "and mobility / k nearest points as options, on in --method paper); robust, slow",
        ),
        MrfPlugin(
            name="fast",
            factory=_make_fast,
            description="template search, MRF1 + MRF2 by Levenberg-Marquardt with robust assignment; "
                        "warm-starts from the previous frame",
        ),
    ]
