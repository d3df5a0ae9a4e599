"""LIBERO helpers: env creation, image convention, protocol constants, scripted expert.

numpy and LIBERO only, never torch: the evaluator and its Ray workers import this package.
"""
