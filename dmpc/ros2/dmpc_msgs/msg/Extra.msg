# A named array of controller-specific values (an observer's estimate, a message age, a solver statistic).

string name
# The values, row-major.
float64[] values
# The array's shape: [] for a scalar (values has one element), [len(values)] for a vector, [rows, cols]
# for a matrix. An empty shape with more than one value is read as a vector.
uint32[] shape
