"""Zenoh key expressions, message types and codecs, session set-up."""
