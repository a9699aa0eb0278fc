"""Thin command-line front ends over the public API."""
