"""Geometry and mass of the VF12-4-like linear probe held by the robot.

Frame P is the probe frame: origin at the centre of the probe face, x the sweep direction (normal
to the image plane, across the face thickness), y lateral (along the face width, the image width),
z axial into the tissue (away from the flange). The probe is mounted on the flange F with P's axes
parallel to F's, so X_FP is a pure translation of ``flange_to_face_m`` along F's z.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from rsv_drake.errors import DefinitionError


@dataclass
class ProbeGeometry:
    """Probe dimensions (m) and mass (kg); defaults match a VF12-4-class linear probe.

    A plain (mutable) dataclass so that it can be a scenario field loaded from YAML.
    """

    face_width_m: float = 0.038  # along P's y: the transducer aperture, the image width
    face_thickness_m: float = 0.010  # along P's x: the elevational footprint
    body_length_m: float = 0.090  # housing length from the mount plate to the face
    body_width_m: float = 0.044  # housing width along y (a little wider than the face)
    body_thickness_m: float = 0.018  # housing thickness along x
    mount_length_m: float = 0.020  # flange adapter plate between the flange and the housing
    mount_radius_m: float = 0.035
    mass_kg: float = 0.35  # probe, cable strain relief and adapter together
    collision_depth_m: float = 0.020  # height of the rigid-hydroelastic face block above the face

    def __post_init__(self) -> None:
        self.validate()

    def validate(self) -> None:
        """Raise DefinitionError naming the first impossible field (YAML loading bypasses init)."""
        for name, value in self.__dict__.items():
            if not np.isfinite(value) or value <= 0:
                raise DefinitionError(f"probe.{name} must be positive and finite, got {value}")
        if self.collision_depth_m > self.body_length_m:
            raise DefinitionError("probe.collision_depth_m must not exceed probe.body_length_m")

    @property
    def flange_to_face_m(self) -> float:
        """Distance (m) from the flange frame F to the face frame P along F's z."""
        return self.mount_length_m + self.body_length_m

    @property
    def face_area_m2(self) -> float:
        """Area of the probe face (m^2)."""
        return self.face_width_m * self.face_thickness_m

    def element_positions_y(self, n_elements: int = 128) -> np.ndarray:
        """Centres (m) of ``n_elements`` equal transducer elements along P's y, ascending."""
        if n_elements < 1:
            raise DefinitionError(f"n_elements must be at least 1, got {n_elements}")
        pitch = self.face_width_m / n_elements
        return (np.arange(n_elements) + 0.5) * pitch - self.face_width_m / 2
