"""The paper's 21-state error-state EKF: the error-state filter, Jacobian parts.

It is the closed-loop error-state filter of :mod:`~.error_state` with the Jacobian parts.

* :class:`JacobianPropagation`: ``Phi`` and ``Qd`` from the error dynamics ``F``, ``G``
  (:mod:`~.ekf`) at the nominal state at the interval's end with the interval's mean
  compensated rate and specific force; intervals longer than MAX_COV_STEP in sub-steps.
* :class:`JacobianModel`: each measurement's own ``(z, H, R)``, its Jacobian at the nominal
  state (:meth:`~.measurements.Measurement.matrices`).
"""
from .error_state import CovarianceStep, ErrorStateFilter, FilterConfig


class JacobianPropagation:
    """``P <- Phi P Phi^T + Qd`` over each sub-step of the interval (module docstring)."""

    def propagate(self, filt, interval, transition):
        rate, force = interval.means()
        P, phi, qd, n = filt.model.propagate(filt.nominal.x, rate, force, interval.time,
                                             filt.jitter_psd(), filt.covariance)
        if not transition:
            return CovarianceStep(P, None, None)
        phi_all, qd_all = phi, qd
        for _ in range(n - 1):
            phi_all = phi @ phi_all
            qd_all = phi @ qd_all @ phi.T + qd
        return CovarianceStep(P, phi_all, qd_all)


class JacobianModel:
    """A measurement's Jacobian at the nominal state."""

    def begin(self, filt):
        pass

    def matrices(self, filt, m, lin):
        return m.matrices(lin)

    def end(self, filt):
        pass


class ErrorStateEkf(ErrorStateFilter):
    """The paper's EKF (module docstring).

    The parameters are those of :class:`~.error_state.ErrorStateFilter` without its parts.
    """

    def __init__(self, config: FilterConfig, t0, nav0, P0, record=False):
        super().__init__(config, t0, nav0, P0, JacobianPropagation(), JacobianModel(),
                         record)
