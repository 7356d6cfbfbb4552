"""Tuning of the IARC: a quasi-random search here; the genetic optimisation of ch. 8 comes
with the tuning issue."""
