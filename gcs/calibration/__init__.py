"""Calibration flights: a bounded excitation flown on live vehicles, recorded for learning them."""
