"""torchrl_bldg.ppo"""
