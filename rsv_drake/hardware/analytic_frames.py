"""``AnalyticNeckFrameSource``: B-mode frames for ``rsv robot-sim`` while the simulation station
has no ultrasound synthesizer of its own.

INTEGRATION POINT. The simulation station is getting its contact-aware
``UltrasoundImageSynthesizer`` (outputs ``us.image``, ``us.image_time``); ``rsv robot-sim``
streams those outputs whenever the station has them and uses this source only otherwise. This
source images :class:`rsv_drake.imaging.testing.AnalyticNeck` (a flat-skinned neck, not the
scenario's phantom) under the true probe pose with :func:`rsv_drake.imaging.bmode.synthesize_frame`:
its frames are real B-mode images that move with the probe, but not of the scanned phantom, and
the coupling is all-or-nothing (coupled while the probe face touches the neck).
"""

from __future__ import annotations

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.math import RigidTransform
from pydrake.systems.framework import LeafSystem

from rsv_drake.imaging.bmode import synthesize_frame
from rsv_drake.imaging.probe import ProbeConfig
from rsv_drake.imaging.sampling import VolumeLabelSampler
from rsv_drake.imaging.testing import AnalyticNeck
from rsv_drake.imaging.tissue import TissueAcoustics


class AnalyticNeckFrameSource(LeafSystem):
    """Frames of an analytic neck at the true probe pose, at a fixed rate.

    .. pydrake_system::

        name: AnalyticNeckFrameSource
        input_ports:
        - probe.pose_true
        - probe.in_contact
        output_ports:
        - us.image
        - us.image_time

    ``probe.pose_true`` is X_WP (RigidTransform); ``probe.in_contact`` a 1-vector (1 coupled,
    0 uncoupled; unconnected: coupled). The analytic neck's skin plane is the horizontal plane
    through ``X_WS``'s origin (its x along the neck axis, z out of the skin).

    Args:
        X_WS: pose of the analytic neck's frame (skin plane) in the world.
        period_s: frame period (s).
        seed: speckle seed.
        config: probe and scanner settings.
    """

    def __init__(
        self,
        X_WS: RigidTransform,
        *,
        period_s: float = 1.0 / 30.0,
        seed: int = 0,
        config: ProbeConfig | None = None,
    ):
        super().__init__()
        self._X_SW = X_WS.inverse()
        self._config = config or ProbeConfig()
        self._acoustics = TissueAcoustics()
        # Voxelized once (0.25 mm) for the synthesizer's fast beam lookup.
        self._neck = VolumeLabelSampler(*AnalyticNeck().voxelize(spacing_m=0.25e-3))
        self._seed = int(seed)
        self._n_elements = self._config.n_elements
        empty = np.zeros((1, 1), np.uint8)
        self._pose = self.DeclareAbstractInputPort(
            "probe.pose_true", AbstractValue.Make(RigidTransform())
        )
        self._contact = self.DeclareVectorInputPort("probe.in_contact", 1)
        self._state = self.DeclareAbstractState(AbstractValue.Make({"image": empty, "time": -1.0}))
        self.DeclarePeriodicUnrestrictedUpdateEvent(period_s, 0.0, self._update)
        ticket = {self.abstract_state_ticket(self._state)}
        self.DeclareAbstractOutputPort(
            "us.image",
            lambda: AbstractValue.Make(empty),
            lambda c, out: out.set_value(c.get_abstract_state(self._state).get_value()["image"]),
            prerequisites_of_calc=ticket,
        )
        self.DeclareVectorOutputPort(
            "us.image_time",
            1,
            lambda c, out: out.SetAtIndex(0, c.get_abstract_state(self._state).get_value()["time"]),
            prerequisites_of_calc=ticket,
        )

    def frame_at(self, X_WP: RigidTransform, coupled: bool) -> np.ndarray:
        """The B-mode image (uint8, rows = depth) at probe pose X_WP."""
        X_SP = (self._X_SW @ X_WP).GetAsMatrix4()
        coupling = np.full(self._n_elements, 1.0 if coupled else 0.0)
        frame = synthesize_frame(
            X_SP, self._neck, coupling, None, self._config, self._acoustics, self._seed
        )
        return frame.image

    def _update(self, context, state) -> None:
        coupled = not self._contact.HasValue(context) or self._contact.Eval(context)[0] > 0.5
        image = self.frame_at(self._pose.Eval(context), coupled)
        state.get_mutable_abstract_state(self._state).set_value(
            {"image": image, "time": context.get_time()}
        )
