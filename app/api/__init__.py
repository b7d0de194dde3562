"""The HTTP API: a thin FastAPI shell over app.processing and app.store."""
