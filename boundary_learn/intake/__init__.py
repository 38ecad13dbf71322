"""Intake: what is measured on an arm to configure it — the checked link pairs
(:mod:`.pairs`) and the tables of a new profile (:mod:`.arm_tables`: home pose, campaign
geometry, workspace floor). A layer above :mod:`boundary_learn.robot` (descriptions) and
:mod:`boundary_learn.sampling` (the exact labeler), so neither depends on the other's user."""
