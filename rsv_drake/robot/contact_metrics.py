"""ContactMetrics: ground-truth probe contact force and face coupling (simulation only)."""

from __future__ import annotations

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.math import RigidTransform
from pydrake.multibody.plant import ContactResults
from pydrake.systems.framework import BasicVector, LeafSystem

from rsv_drake.robot.contact_analysis import face_contact, patch_from_contact_results
from rsv_drake.robot.probe_geometry import ProbeGeometry


class ContactMetrics(LeafSystem):
    """Summaries of the true contact between the probe face and the neck.

    .. pydrake_system::

        name: ContactMetrics
        input_ports:
        - contact_results
        - probe.pose_true
        output_ports:
        - force
        - face

    ``force`` (1, N): the total contact force on the probe along -P's z (the force with which the
    probe presses; all of the probe's hydroelastic contacts). ``face`` (5): face contact area
    (m^2), face fraction, face normal force (N), pressure centroid x and y in P (m; NaN without
    contact). Only sim-only consumers (``rsv simulate``, tests) use it.

    Args:
        probe: probe geometry (face size).
        probe_geometry_id: the GeometryId of the probe face's collision geometry.
    """

    def __init__(self, probe: ProbeGeometry, probe_geometry_id):
        super().__init__()
        self._probe = probe
        self._gid = probe_geometry_id
        self._results = self.DeclareAbstractInputPort(
            "contact_results", AbstractValue.Make(ContactResults())
        )
        self._pose = self.DeclareAbstractInputPort(
            "probe.pose_true", AbstractValue.Make(RigidTransform())
        )
        self.DeclareVectorOutputPort("force", 1, self._calc_force)
        self.DeclareVectorOutputPort("face", 5, self._calc_face)

    def _calc_force(self, context, output: BasicVector) -> None:
        results = self._results.Eval(context)
        z_P = self._pose.Eval(context).rotation().col(2)
        total = np.zeros(3)
        for i in range(results.num_hydroelastic_contacts()):
            info = results.hydroelastic_contact_info(i)
            s = info.contact_surface()
            if self._gid == s.id_M():
                total += info.F_Ac_W().translational()
            elif self._gid == s.id_N():
                total -= info.F_Ac_W().translational()
        output.SetFromVector([-float(z_P @ total)])

    def _calc_face(self, context, output: BasicVector) -> None:
        patch = patch_from_contact_results(self._results.Eval(context), self._gid)
        fc = face_contact(
            patch,
            self._pose.Eval(context),
            face_width_m=self._probe.face_width_m,
            face_thickness_m=self._probe.face_thickness_m,
        )
        output.SetFromVector(
            [fc.area_m2, fc.face_fraction, fc.normal_force_n, fc.centroid_P[0], fc.centroid_P[1]]
        )


def AddContactMetrics(builder, station, probe: ProbeGeometry) -> ContactMetrics:  # noqa: N802
    """Add :class:`ContactMetrics` named ``contact_metrics`` reading the simulation station's
    ground truth (``contact_results``, ``probe.pose_true``)."""
    from rsv_drake.robot.models import probe_face_geometry_id

    plant = station.GetSubsystemByName("plant")
    metrics = builder.AddNamedSystem(
        "contact_metrics", ContactMetrics(probe, probe_face_geometry_id(plant))
    )
    for name in ("contact_results", "probe.pose_true"):
        builder.Connect(station.GetOutputPort(name), metrics.GetInputPort(name))
    return metrics
