"""Modules generated ahead of time by ``python -m protocols.regenerate``; do not edit."""
