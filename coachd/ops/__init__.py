"""Running coachd as services on a lab PC (systemd units, their installation)."""
