"""``[detector]``: the person detector's model and how it runs."""

from __future__ import annotations

from typing import Literal

from pydantic import Field

from .base import Table


class DetectorConfig(Table):
    """The person detector run on the sections and views."""

    backend: Literal["auto", "yolox", "ultralytics", "motion"] = Field(
        "auto",
        description=(
            '"yolox", "ultralytics", or "auto", which tells YOLOX and Ultralytics exports apart by their output layout; '
            '"motion" is background subtraction (also the fallback when the model file is missing).'
        ),
    )
    model: str = Field("yolox_nano_416.onnx", description="File name in the models folder, or a path.")
    input_width: int = Field(
        416,
        ge=32,
        le=4096,
        multiple_of=32,
        description="Model input width per section, pixels (a multiple of 32); 416x320 fits a 4:3 section without padding.",
    )
    input_height: int = Field(320, ge=32, le=4096, multiple_of=32, description="Model input height per section, pixels (a multiple of 32).")
    person_class: int = Field(0, ge=0, description='Class index of "person" in the model\'s classes (COCO: 0).')
    score_threshold: float = Field(0.3, ge=0.0, le=1.0, description="Minimum score of a box (YOLOX: objectness x class).")
    nms_iou: float = Field(0.45, gt=0.0, le=1.0, description="IoU of the per-section NMS: boxes overlapping more are one.")
    threads: int = Field(0, ge=0, le=256, description="onnxruntime threads; 0 = all cores available to the process.")
    min_box_height: float = Field(8.0, ge=0.0, description="Boxes shorter than this many input-frame pixels are dropped.")
    provider: Literal["cpu", "openvino", "cuda", "tensorrt", "auto"] = Field(
        "cpu",
        description=(
            'Where inference runs: "cpu" (onnxruntime\'s CPU provider), "openvino" (its OpenVINO execution provider, for '
            'Intel CPUs and GPUs: `pip install onnxruntime-ep-openvino`), "cuda", "tensorrt", or "auto" (the first of '
            "tensorrt, cuda, openvino, cpu that is installed). One that is missing logs one line and uses the CPU."
        ),
    )
    precision: Literal["auto", "fp32", "bf16", "fp16"] = Field(
        "auto",
        description=(
            'OpenVINO\'s inference precision: "auto" (the device\'s default; bf16 where the processor has AMX), "fp32", "bf16", "fp16".'
        ),
    )
