"""Training the policies: PPO with a centralised critic (CTDE) on batched twin fleets."""
