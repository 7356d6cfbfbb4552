"""Controllers with a uniform discrete step (open loop, baseline; the IARC plugs in here)."""
