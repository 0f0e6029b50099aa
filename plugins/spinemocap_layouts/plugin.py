"""Registers the built-in ``kinesio-5cm`` layout."""

from __future__ import annotations

from spinemocap.api import LayoutPlugin, TapeLayout, hookimpl, kinesio_layout


def kinesio_5cm(rows: int | None = None) -> TapeLayout:
    return kinesio_layout(9 if rows is None else rows)


@hookimpl
def spinemocap_layouts() -> list[LayoutPlugin]:
    return [
        LayoutPlugin(
            name="kinesio-5cm",
            factory=kinesio_5cm,
            description="5 cm kinesiology tape, rows of 2 and 3 holes (10 mm), 22 mm pitch; 9 rows = 22 dots",
        )
    ]
