"""torchrl_bldg.es"""
