"""The paper's model, pure and array-first.

The unicycle (1), (22); the Kanayama error (5), (6) and the costs (12), (13); SBOC (4)
and SSOC; the
RH-LF law (14), (23); the same formulas as CasADi expressions.
"""
