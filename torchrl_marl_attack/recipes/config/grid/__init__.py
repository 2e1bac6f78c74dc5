"""Hydra configs of the recipes (YAML files; a package so that Hydra finds them in an installed wheel)."""
