"""The shipped trained models (``models/``: predictor weights and response models).

Found through ``importlib.resources`` (``gcs.core.settings.MODELS``); users add their own model
folders through the settings instead of editing these.
"""
