"""The assets tests use the session-wide ``face_model`` fixture of tests/conftest.py."""
