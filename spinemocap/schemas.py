"""The JSON Schemas in ``schemas/``, generated from the pydantic models that validate each format.

Every schema file comes from one model listed in :data:`SCHEMA_MODELS`; to add a format, add its
file name and model there and regenerate::

    python -m spinemocap.schemas            # rewrite every schema in schemas/
    python -m spinemocap.schemas --check    # exit 1 and name the files that drifted

Example files are matched to a schema by name: ``anything.<kind>.json`` is validated against
``<kind>.schema.json`` (see :func:`schema_for_example`).
"""

from __future__ import annotations

import argparse
import json
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

from pydantic import BaseModel

from spinemocap.config import TrackConfig
from spinemocap.export.export_config import ExportConfig
from spinemocap.io.ground_truth import GroundTruthModel
from spinemocap.io.layout_file import LayoutModel
from spinemocap.io.track import TrackMeta

SCHEMA_MODELS: dict[str, type[BaseModel]] = {
    "layout.schema.json": LayoutModel,
    "config.schema.json": TrackConfig,
    "track.schema.json": TrackMeta,
    "ground_truth.schema.json": GroundTruthModel,
    "export_config.schema.json": ExportConfig,
}
"""Schema file name (in ``schemas/``) → the pydantic model it is generated from."""

SCHEMA_DIR = Path(__file__).resolve().parents[1] / "schemas"
"""``schemas/`` of the source tree (an installed package has no such folder: pass ``--out``)."""

REGENERATE_COMMAND = "python -m spinemocap.schemas"


def schema_of(model: type[BaseModel]) -> dict[str, Any]:
    """The JSON Schema (draft 2020-12) of ``model``, as pydantic generates it for validation."""
    return model.model_json_schema(mode="validation")


def render(model: type[BaseModel]) -> str:
    """The exact text of a schema file: 2-space indented JSON and a final newline."""
    return json.dumps(schema_of(model), indent=2, ensure_ascii=False) + "\n"


def write_schemas(directory: str | Path = SCHEMA_DIR,
                  models: Mapping[str, type[BaseModel]] = SCHEMA_MODELS) -> list[Path]:
    """Write every schema into ``directory`` (atomically); return the files written."""
    from spinemocap.io.atomic import write_text_atomic

    directory = Path(directory)
    return [write_text_atomic(directory / name, render(model)) for name, model in models.items()]


def drifted(directory: str | Path = SCHEMA_DIR,
            models: Mapping[str, type[BaseModel]] = SCHEMA_MODELS) -> list[str]:
    """Names of schema files in ``directory`` that are missing or differ from their model."""
    directory = Path(directory)
    stale = []
    for name, model in models.items():
        path = directory / name
        if not path.is_file() or path.read_text(encoding="utf-8") != render(model):
            stale.append(name)
    return stale


def schema_for_example(path: str | Path) -> str | None:
    """The schema file name for an example named ``<anything>.<kind>.json``, or None."""
    parts = Path(path).name.split(".")
    if len(parts) < 3 or parts[-1] != "json":
        return None
    name = f"{parts[-2]}.schema.json"
    return name if name in SCHEMA_MODELS else None


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog=REGENERATE_COMMAND, description="Regenerate the JSON Schemas in schemas/.")
    parser.add_argument("--out", type=Path, default=SCHEMA_DIR, help="folder of the schema files")
    parser.add_argument("--check", action="store_true", help="only check; exit 1 if any file drifted")
    args = parser.parse_args(argv)
    if args.check:
        stale = drifted(args.out)
        for name in stale:
            print(f"{args.out / name} is out of date; regenerate: {REGENERATE_COMMAND}")
        return 1 if stale else 0
    for path in write_schemas(args.out):
        print(f"wrote {path}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
