"""Smoothed particle hydrodynamics for the shallow-water equations (SPEC §2)."""
