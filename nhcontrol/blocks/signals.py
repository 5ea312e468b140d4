"""Signal names shared by several blocks: the contract of docs/design.md."""

#: What every estimator outputs and every controller reads.
ESTIMATE_SIGNALS = ("x_hat", "y_hat", "theta_hat", "v_hat", "omega_hat")
#: The measured pose (sensor outputs, observer inputs).
MEAS_SIGNALS = ("x_meas", "y_meas", "theta_meas")
