"""Launcher, process supervision, fault plans, onboard bundles and the `zenswarm` CLI."""
