"""The paper's analyses: statistics, behaviour measures, robustness."""
