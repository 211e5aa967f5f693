"""Joint and workspace limits, the latching fault gate and watchdogs."""
