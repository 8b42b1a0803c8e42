"""The shipped configuration files: vehicle types, scenarios, fleets, wind, campaigns and the station's configs.

Installed as the package ``gcs.configs`` (pyproject.toml maps it to this folder) and found through
``importlib.resources`` (``gcs.core.settings.CONFIGS``); users add their own folders through the
settings instead of editing these.
"""
