"""Advice clients, protocol emulators (FRI robot, UR controller, CAN motors), operator CLIs."""
