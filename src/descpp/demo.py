"""``descpp demo``: placeholder until the evaluation lands (replaced below)."""
def register(sub):
    pass
