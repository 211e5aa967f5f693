"""CAN-bus arms of quasi-direct-drive motors in MIT mode (CubeMars AK, Damiao DM)."""
