"""Helpers of the tests (not tests): the scene writer, elastic problems, MPI cases, paths."""
