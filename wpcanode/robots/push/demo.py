"""``wpcanode demo --robot push``: placeholder until the experiment lands."""
