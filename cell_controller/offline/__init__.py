"""Offline tools on recordings and tables: analysis, re-simulation, benchmarks."""
