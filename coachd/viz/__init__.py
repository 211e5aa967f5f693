"""The recorder: bus → Rerun, blueprints."""
