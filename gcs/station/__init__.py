"""The ground station's service around the mission loop: the mission manager, the REST API and console feed, the
store, the operational log, the configuration file and `gcs serve`."""
