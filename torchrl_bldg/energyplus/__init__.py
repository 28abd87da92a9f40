"""torchrl_bldg.energyplus"""
