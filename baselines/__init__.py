"""Scripted policies behind one Policy protocol: DNN, Lloyd/CVT, assignment, hover, random."""
