"""Driver interface and its implementations (mujoco, kuka_fri, ur_rtde, can)."""
