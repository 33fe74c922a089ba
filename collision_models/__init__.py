"""Collision world data (wheelchair, seated user, ADL environments, arm envelope) and its loaders."""
