"""The ground station's REST API and telemetry WebSocket under /api/v1 (FastAPI)."""
