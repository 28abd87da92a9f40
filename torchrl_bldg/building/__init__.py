"""torchrl_bldg.building"""
