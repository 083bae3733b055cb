"""Run plumbing: task wrapper, run directories, atomic file helpers, tiny test fixtures."""
