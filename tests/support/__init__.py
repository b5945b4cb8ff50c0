"""Helpers several test modules share (imported as modules; no tests of their own)."""
