"""One router per resource under ``/api/v1`` (see :func:`api.app.create_app`)."""
