"""torchrl_bldg.modules"""
