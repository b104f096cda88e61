"""Measuring the appliance: MOTChallenge files and metrics, simulated scenarios, the scenario suite, benchmarks."""
