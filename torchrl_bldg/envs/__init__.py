"""torchrl_bldg.envs"""
