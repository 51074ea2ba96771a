"""Developer tools that are not part of the daemon (test VMs and the like)."""
