"""Policies behind one API (see :mod:`isp.policies.base`): ISP-SO(3), ISP-SO(2) and the baselines."""
