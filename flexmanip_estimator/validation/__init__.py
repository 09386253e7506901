"""Validation on a seeded random family of simulated recordings (issue 12, item 7).

``family`` draws and generates them (MuJoCo, cached under ``out/family/``), ``score`` replays and scores
them against the truth; ``python -m flexmanip_estimator.validation`` runs both.
"""
