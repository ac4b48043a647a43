"""Command-line front ends: thin click commands over the library functions."""
