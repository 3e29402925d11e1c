"""The model card (card.json of an exported folder) as a typed, validated dataclass.

export/card.py writes it (through `ModelCard.from_dict`, so an export can never write a card
this reader refuses); everything else reads it with `ModelCard.read(folder)`: the pipeline, the
service's /v1/model, evaluation and the benches. Fields follow docs/interfaces.md ("card.json");
the ones inference needs are typed attributes, the rest (parameter counts, parity, metrics,
versions, training provenance) stays in `document`, the card as written.

    card = ModelCard.read("models/default")      # ModelFolderError when absent or invalid
    card.verify_files(folder, check_hashes=True)  # every file's size and sha256

    python -m maskgrasp.card models/default      # validates the card and every file
"""

from __future__ import annotations

import hashlib
import json
import sys
from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import Any

from maskgrasp.geometry import RESIZE_MODES

CARD_FORMAT = 1
CARD_FILE = "card.json"
GRAPHS = ("image_encoder", "grasp_decoder", "text_encoder")


class ModelFolderError(RuntimeError):
    """The exported folder is missing, incomplete, corrupt or does not match its card."""


@dataclass(frozen=True)
class Calibration:
    """Temperatures and the presence threshold; the defaults are an uncalibrated model's."""

    score_temperature: float = 1.0
    presence_temperature: float = 1.0
    presence_threshold: float = 0.5

    @classmethod
    def from_dict(cls, values: dict[str, Any] | None) -> Calibration:
        """Known numeric fields of a calibration record (other keys describe how it was fitted)."""
        values = values or {}
        known = {f.name for f in fields(cls)}
        return cls(**{k: float(v) for k, v in values.items() if k in known})

    def to_dict(self) -> dict[str, float]:
        return {f.name: float(getattr(self, f.name)) for f in fields(self)}


@dataclass(frozen=True)
class FileEntry:
    sha256: str
    bytes: int


@dataclass(frozen=True)
class ModelCard:
    name: str
    version: str
    architecture: str
    interim: bool
    input_size: int
    resize: str  # maskgrasp.geometry.RESIZE_MODES: how a picture becomes the model input
    antialias: float  # maskgrasp.preprocess.prefilter's strength before the warp; 0 = none
    mean: tuple[float, float, float]
    std: tuple[float, float, float]
    text_dim: int
    max_tokens: int
    text_inputs: tuple[str, ...]
    tokenizer: str
    feature_names: tuple[str, ...]  # the image encoder's outputs = the decoder's image inputs
    decoder_outputs: tuple[str, ...]
    graphs: dict[str, str]
    calibration: Calibration
    files: dict[str, FileEntry]
    card_format: int = CARD_FORMAT
    document: dict[str, Any] = field(default_factory=dict, compare=False, repr=False)

    @classmethod
    def from_dict(cls, document: dict[str, Any]) -> ModelCard:
        """Validate a card document; raises ModelFolderError naming the first bad field."""
        if not isinstance(document, dict):
            raise ModelFolderError("card.json is not a JSON object")
        card_format = document.get("card_format")
        if card_format != CARD_FORMAT:
            raise ModelFolderError(
                f"card_format {card_format!r}: this version reads card_format {CARD_FORMAT}"
            )
        try:
            preprocess, text = document["preprocess"], document["text"]
            outputs = document["outputs"]
            files = {
                str(path): FileEntry(str(entry["sha256"]), int(entry["bytes"]))
                for path, entry in document["files"].items()
            }
            card = cls(
                name=str(document["name"]),
                version=str(document["version"]),
                architecture=str(document.get("architecture", "")),
                interim=bool(document.get("interim", False)),
                input_size=int(document["input_size"]),
                resize=str(preprocess["resize"]),
                # Cards written before the prefilter existed were fed without one.
                antialias=float(preprocess.get("antialias", 0.0)),
                mean=_triple(preprocess["mean"], "preprocess.mean"),
                std=_triple(preprocess["std"], "preprocess.std"),
                text_dim=int(text["dim"]),
                max_tokens=int(text["max_tokens"]),
                text_inputs=tuple(str(name) for name in text["inputs"]),
                tokenizer=str(text.get("tokenizer", "tokenizer/tokenizer.json")),
                feature_names=tuple(str(name) for name in outputs["image_encoder"]),
                decoder_outputs=tuple(str(name) for name in outputs["grasp_decoder"]),
                graphs={g: str(document.get("graphs", {}).get(g, f"{g}.onnx")) for g in GRAPHS},
                calibration=Calibration.from_dict(document.get("calibration")),
                files=files,
                card_format=CARD_FORMAT,
                document=document,
            )
        except (KeyError, TypeError, ValueError, AttributeError) as error:
            raise ModelFolderError(
                f"card.json is invalid: {type(error).__name__} {error}"
            ) from None
        card.check()
        return card

    def check(self) -> None:
        if self.input_size <= 0 or self.text_dim <= 0 or self.max_tokens <= 0:
            raise ModelFolderError("card.json: input_size, text.dim and max_tokens must be > 0")
        if not self.files:
            raise ModelFolderError("card.json lists no files")
        if "input_ids" not in self.text_inputs or "attention_mask" not in self.text_inputs:
            raise ModelFolderError("card.json: text.inputs needs input_ids and attention_mask")
        for name in ("rects", "scores", "presence"):
            if name not in self.decoder_outputs:
                raise ModelFolderError(f"card.json: outputs.grasp_decoder lacks {name!r}")
        missing = [
            path for path in (*self.graphs.values(), self.tokenizer) if path not in self.files
        ]
        if missing:
            raise ModelFolderError(f"card.json: {missing} not in its file table")
        if min(self.std) <= 0:
            raise ModelFolderError("card.json: preprocess.std must be positive")
        if self.resize not in RESIZE_MODES:
            raise ModelFolderError(f"card.json: preprocess.resize must be one of {RESIZE_MODES}")
        if not 0 <= self.antialias <= 4:
            raise ModelFolderError("card.json: preprocess.antialias must be in 0..4")

    @classmethod
    def read(cls, folder: str | Path) -> ModelCard:
        path = Path(folder) / CARD_FILE
        if not path.is_file():
            raise ModelFolderError(f"no {CARD_FILE} in {folder}")
        try:
            document = json.loads(path.read_text())
        except (json.JSONDecodeError, UnicodeDecodeError) as error:
            raise ModelFolderError(f"{path} is not valid JSON: {error}") from error
        return cls.from_dict(document)

    def verify_files(self, folder: str | Path, check_hashes: bool = True) -> None:
        """Every file the card lists exists with its size (and sha256); raises ModelFolderError."""
        for relative, expected in self.files.items():
            path = Path(folder) / relative
            if not path.is_file():
                raise ModelFolderError(f"missing model file {path}")
            size = path.stat().st_size
            if size != expected.bytes:
                raise ModelFolderError(f"{path}: {size} bytes, card says {expected.bytes}")
            if check_hashes and sha256_of(path) != expected.sha256:
                raise ModelFolderError(
                    f"{path}: sha256 differs from the card (corrupt or replaced)"
                )


def _triple(values: Any, name: str) -> tuple[float, float, float]:
    items = [float(value) for value in values]
    if len(items) != 3:
        raise ValueError(f"{name} needs 3 values, has {len(items)}")
    return items[0], items[1], items[2]


def sha256_of(path: Path) -> str:
    digest = hashlib.sha256()
    with path.open("rb") as handle:
        for block in iter(lambda: handle.read(1 << 20), b""):
            digest.update(block)
    return digest.hexdigest()


def file_table(folder: Path) -> dict[str, dict[str, Any]]:
    """{relative path: {sha256, bytes}} for every file except card.json itself."""
    table = {}
    for path in sorted(folder.rglob("*")):
        if path.is_file() and path.name != CARD_FILE:
            relative = path.relative_to(folder).as_posix()
            table[relative] = {"sha256": sha256_of(path), "bytes": path.stat().st_size}
    return table


if __name__ == "__main__":
    loaded = ModelCard.read(sys.argv[1])
    loaded.verify_files(sys.argv[1])
    print(f"{loaded.name} {loaded.version}: card_format {loaded.card_format}, files verified")
