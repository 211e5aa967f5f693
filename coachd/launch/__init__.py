"""Starting the system's processes together: the demo's orchestration."""
