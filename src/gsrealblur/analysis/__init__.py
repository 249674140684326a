"""Analyses: pose accuracy against ground truth, blur statistics, pose benchmark, plots."""
