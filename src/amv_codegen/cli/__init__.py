"""Command-line front ends: argument parsing, the one-line error, exit codes, run directories."""
