"""Typed schema and loader for the YAML profiles, and the shipped profiles."""
