"""What the bridge solver needs from a bridge model: the ``BridgeModel`` protocol.

The 2D beam (``beam.BeamModel``), its modal reduction (``beam.ModalBeam``), the 3D frame
(``frame3d.FrameModel``), a bridge given by its matrices (``imported.MatrixModel``) and the modal
reduction of either or imported modes (``frame3d.ModalModel``) all satisfy it; the solver
(``solver.BridgeSolver``) uses nothing else of a model.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import TYPE_CHECKING, Protocol, runtime_checkable

import numpy as np
import scipy.sparse as sp

if TYPE_CHECKING:
    from railvbi.bridge.beam import BeamModel, ModalBeam
    from railvbi.bridge.frame3d import FrameModel, ModalModel
    from railvbi.bridge.imported import MatrixModel


@runtime_checkable
class BridgeModel(Protocol):
    """An assembled linear bridge: M ü + C u̇ + K u = F + W^B lam^B (docs/formulation.md §4).

    Attributes
    ----------
    M, K, C : sparse (n_dof, n_dof) mass [kg], stiffness [N/m] and damping [N s/m] matrices
        (generalized for modal models)
    monitor_components : the components ``monitor_rows`` accepts ("z"; 3D: "z", "y")
    """

    @property
    def M(self) -> sp.csr_matrix: ...  # noqa: N802 - M, K, C as in the equations

    @property
    def K(self) -> sp.csr_matrix: ...  # noqa: N802

    @property
    def C(self) -> sp.csr_matrix: ...  # noqa: N802

    @property
    def monitor_components(self) -> tuple[str, ...]: ...

    @property
    def n_dof(self) -> int:
        """Number of DOFs of the assembled system (modes for modal models)."""
        ...

    @property
    def track_dofs(self) -> np.ndarray:
        """The DOFs contact rows can load (every mode for modal models)."""
        ...

    def contact_rows(
        self, x, kinds: Sequence[str] | None = None, offsets=None
    ) -> tuple[np.ndarray, np.ndarray]:
        """One row of W^B per contact at positions ``x`` [m]: (dofs, vals), each (n, k); held
        DOFs and contacts off the bridge as index 0 / value 0. ``kinds`` "z" or "y" per contact,
        ``offsets`` their lateral offsets from the track centre line [m]."""
        ...

    def monitor_rows(self, x, component: str = "z") -> tuple[np.ndarray, np.ndarray]:
        """Rows (dofs, vals) giving the ``component`` displacement at positions ``x`` [m]."""
        ...


if TYPE_CHECKING:  # mypy checks that every bridge model satisfies the protocol

    def _models_satisfy_the_protocol(
        beam: BeamModel,
        modal_beam: ModalBeam,
        frame: FrameModel,
        modal_frame: ModalModel,
        matrices: MatrixModel,
    ) -> list[BridgeModel]:
        a: BridgeModel = beam
        b: BridgeModel = modal_beam
        c: BridgeModel = frame
        d: BridgeModel = modal_frame
        e: BridgeModel = matrices
        return [a, b, c, d, e]
