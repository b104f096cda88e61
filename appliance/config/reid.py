"""``[reid]``: the appearance embeddings of the matching cascade."""

from __future__ import annotations

from typing import Literal

from pydantic import Field

from .base import Table


class ReidConfig(Table):
    """The appearance embedder."""

    enabled: bool = Field(True, description="Appearance embeddings for the matching cascade; false tracks on motion and IoU only.")
    model: str = Field(
        "person-reidentification-retail-0288.onnx",
        description="person-reidentification-retail-0288.onnx (fast) or -0287.onnx (larger, more accurate).",
    )
    sessions: int = Field(
        0, ge=0, le=64, description="Parallel onnxruntime sessions for crops (the models take one crop at a time); 0 = one per core."
    )
    max_crops_per_frame: int = Field(
        8, ge=0, le=1000, description="At most this many crops are embedded per frame, the most ambiguous first; 0 = no cap."
    )
    provider: Literal["detector", "cpu", "openvino", "cuda", "tensorrt", "auto"] = Field(
        "detector",
        description=(
            'Where the embedder runs: "detector" (wherever detector.provider puts the detector, at its precision) or a '
            "provider of its own (cpu, openvino, cuda, tensorrt, auto, as detector.provider); a missing one logs one line "
            "and uses the CPU."
        ),
    )
    perspective_beyond_deg: float = Field(
        45.0,
        ge=0.0,
        le=90.0,
        description=(
            "A box centred beyond this pitch (degrees, up or down: below or above the band) is cropped from a perspective "
            "view fitted to it, not from the panorama, which stretches people sideways there (90: never)."
        ),
    )
