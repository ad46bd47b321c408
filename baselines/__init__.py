"""Scripted policies behind one Policy protocol: DNN transport, Lloyd/CVT, assignment, hover, random."""
