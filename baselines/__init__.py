"""Experiments on sync-env: reproduce the paper, benchmark controllers, train RL, measure speed."""
