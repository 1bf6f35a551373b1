"""The paper's February-2024 weekday sets (section 4.1)."""

LEARNING_DATES = [f"2024-02-{d:02d}" for d in (1, 2, 5, 6, 7, 8, 9, 12, 13, 14, 15, 16, 20, 21)]
TEST_DATES = [f"2024-02-{d:02d}" for d in (22, 23, 26, 27, 28, 29)]
