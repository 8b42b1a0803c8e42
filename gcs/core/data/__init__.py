"""The packaged defaults: vehicle types, scenarios, fleets, wind, station configs and trained models.

Found through ``importlib.resources`` (``gcs.core.settings.PACKAGED``); users add their own
folders through the settings instead of editing these.
"""
