"""The QP layer: the tracking MPC problem of one agent, built once and re-solved every step.

* :mod:`baselines.qp.mpc_qp`: the condensed tracking QP with soft rows and speed caps, solved by
  DAQP (:class:`~baselines.qp.mpc_qp.DenseTrackingQP`, the fast path) or through CVXPY
  (:class:`~baselines.qp.mpc_qp.CvxpyTrackingQP`, the reference the tests compare it with).
"""
