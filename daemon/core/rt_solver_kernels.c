/* retargetd core: the solver's dispatch tables by instruction set
 * (rt_solver_kernels.h). */
#include <stddef.h>

#include "rt_solver_kernels.h"

const rt_solver_kernels *rt_solver_kernels_for(int isa)
{
	static const rt_solver_kernels *const table[] = {
	    &rt_kernels_scalar,
#if RT_SOLVER_X86
	    &rt_kernels_avx2,
	    &rt_kernels_avx512,
#endif
	};
	for (size_t i = 0; i < sizeof table / sizeof table[0]; i++)
		if (table[i]->isa == isa)
			return table[i];
	return NULL;
}
