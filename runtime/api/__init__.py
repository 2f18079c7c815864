"""The grasp query HTTP API (FastAPI); ``runtime.api.app.create_app`` builds it."""
