"""MaskGrasp network parts; see maskgrasp/model/maskgrasp.py for the composition."""
