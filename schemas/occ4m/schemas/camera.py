"""Camera calibration and camera frames."""

from __future__ import annotations

import math
from typing import Annotated, Literal

from pydantic import BaseModel, Field, field_validator

from occ4m.schemas.types import MESSAGE, Finite, Time

Row3 = Annotated[list[Finite], Field(min_length=3, max_length=3)]
Row4 = Annotated[list[Finite], Field(min_length=4, max_length=4)]

#: Tolerance on R^T R = I for world_to_camera: calibrations arrive rounded (docs/DESIGN.md).
ORTHONORMAL_TOL = 1e-4


class CameraInfo(BaseModel):
    """A calibrated pinhole camera at one instant: intrinsics K and the extrinsic T_{C<-W} of paper eq. 1.

    `world_to_camera` maps homogeneous world points to camera coordinates in the OpenCV convention
    (x right, y down, z forward), as ManiSkill's `extrinsic_cv`.
    """

    model_config = MESSAGE

    name: str = Field(min_length=1, max_length=64)
    width: int = Field(gt=0, le=16384)
    height: int = Field(gt=0, le=16384)
    K: Annotated[list[Row3], Field(min_length=3, max_length=3, description="3x3 intrinsic matrix")]
    world_to_camera: Annotated[
        list[Row4], Field(min_length=3, max_length=3, description="3x4 rigid transform T_{C<-W}")
    ]

    @field_validator("K")
    @classmethod
    def _intrinsics(cls, K: list[list[float]]) -> list[list[float]]:
        if K[0][0] <= 0 or K[1][1] <= 0:
            raise ValueError("K must have positive focal lengths K[0][0] and K[1][1]")
        if K[1][0] != 0 or K[2][0] != 0 or K[2][1] != 0 or K[2][2] != 1:
            raise ValueError("K must be upper triangular with K[2] == [0, 0, 1]")
        return K

    @field_validator("world_to_camera")
    @classmethod
    def _rigid(cls, T: list[list[float]]) -> list[list[float]]:
        R = [row[:3] for row in T]
        for i in range(3):
            for j in range(3):
                dot = sum(R[k][i] * R[k][j] for k in range(3))
                if abs(dot - (1.0 if i == j else 0.0)) > ORTHONORMAL_TOL:
                    raise ValueError(
                        f"world_to_camera is not a rigid transform: its rotation is not orthonormal "
                        f"(column {i} . column {j} = {dot:.6f}, tolerance {ORTHONORMAL_TOL})"
                    )
        det = (
            R[0][0] * (R[1][1] * R[2][2] - R[1][2] * R[2][1])
            - R[0][1] * (R[1][0] * R[2][2] - R[1][2] * R[2][0])
            + R[0][2] * (R[1][0] * R[2][1] - R[1][1] * R[2][0])
        )
        if not math.isclose(det, 1.0, abs_tol=3 * ORTHONORMAL_TOL):
            raise ValueError(f"world_to_camera is not a rigid transform: det(R) = {det:.6f}, expected +1")
        return T


class CameraFrame(BaseModel):
    """Header of an image on `occ4m/<robot>/camera/<camera>/frame`.

    The pixels travel as the Zenoh payload (`encoding`), this header as the sample's attachment, so an
    image is never base64-inflated. `depth_encoding` is set when a depth image follows the colour image.
    """

    model_config = MESSAGE

    t: Time
    frame: int = Field(ge=0)
    camera: CameraInfo
    encoding: Literal["png", "rgb8"] = "png"
    depth_encoding: Literal["png16mm", "none"] = "none"
