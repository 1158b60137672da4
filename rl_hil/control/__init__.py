"""Classical baselines: LQR/LQT design, the motor LQ tracker, QUBE balance and energy swing-up."""
