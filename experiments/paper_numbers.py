"""The paper's reported numbers, to print beside ours (Table 1: averages of 20 runs, i5-12500)."""

TABLE1 = {
    "N = 2": {"num_solves": 3126.5, "total_time_s": 19.654, "solves_per_s": 159.0},
    "N = 10": {"num_solves": 2272.3, "total_time_s": 19.173, "solves_per_s": 118.48},
    "N = 10 (barrier)": {"num_solves": 2188.9, "total_time_s": 19.318, "solves_per_s": 113.16},
    "N = 20": {"num_solves": 1664.2, "total_time_s": 18.963, "solves_per_s": 87.694},
    "N vary": {"num_solves": 2663.9, "total_time_s": 18.783, "solves_per_s": 141.67},
}

# Qualitative claims of the paper that the report checks.
CLAIMS = {
    "fig1": "Paths for N = 2, 8, 15, 20 on the training scenario; N near 20 are virtually identical.",
    "fig4": "The variable-horizon path is close to N = 20's.",
    "fig5": "The horizon switches up near each obstacle (to a size-scaled value) and back to 2.",
    "fig6": "Solve rate falls as N grows; N vary loses little against N = 2; the barrier "
    "variant is slightly slower than plain N = 10.",
    "fig7": "RMS curvature of N vary is far below N = 2's and close to N = 20's; the barrier "
    "path is slightly less smooth than plain N = 10.",
}
