"""The operator web console: static files (plain ES modules, canvas drawing) served by the API app at ``/``."""
