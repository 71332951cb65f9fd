"""Learning agents: behaviour cloning (IL), one parametrised DDPG / TD3 / TD3-LSTM, and IL-TD3 selection."""
