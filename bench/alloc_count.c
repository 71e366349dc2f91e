/* retarget-bench: counting heap allocations.
 *
 * The bench binary defines malloc, calloc, realloc, free and the aligned
 * allocators itself, counting each allocation and forwarding to glibc's
 * own entry points (__libc_malloc and friends). Defined in the executable,
 * they interpose for every shared library too (libstdc++'s operator new,
 * Ceres, liblbfgs), so "allocations per frame" covers everything a solver
 * does, not only the calls we can see. glibc only: elsewhere the count
 * stays at zero and the bench says so.
 *
 * Not under AddressSanitizer, which brings its own allocator (and
 * intercepts functions like strdup that allocate from it): there the hook
 * is left out and the bench reports allocations as not counted.
 *
 * Single-threaded use is assumed (the bench runs on one core; Ceres is
 * asked for one thread): a relaxed atomic keeps it correct anyway.
 */
#include <stdatomic.h>
#include <stddef.h>
#include <stdint.h>
#include <errno.h>

#include "bench.h"

#if defined(__GLIBC__) || defined(__linux__)
#include <features.h>
#endif

#if defined(__GLIBC__) && !defined(__SANITIZE_ADDRESS__)
#define RT_BENCH_COUNTING 1
extern void *__libc_malloc(size_t size);
extern void *__libc_calloc(size_t n, size_t size);
extern void *__libc_realloc(void *p, size_t size);
extern void *__libc_memalign(size_t align, size_t size);
extern void __libc_free(void *p);

static _Atomic uint64_t allocs;

static inline void count(void)
{
	atomic_fetch_add_explicit(&allocs, 1, memory_order_relaxed);
}

void *malloc(size_t size)
{
	count();
	return __libc_malloc(size);
}

void *calloc(size_t n, size_t size)
{
	count();
	return __libc_calloc(n, size);
}

void *realloc(void *p, size_t size)
{
	count();
	return __libc_realloc(p, size);
}

void free(void *p)
{
	__libc_free(p);
}

void *aligned_alloc(size_t align, size_t size)
{
	count();
	return __libc_memalign(align, size);
}

void *memalign(size_t align, size_t size);
void *memalign(size_t align, size_t size)
{
	count();
	return __libc_memalign(align, size);
}

int posix_memalign(void **out, size_t align, size_t size)
{
	/* power of two and a multiple of sizeof(void *), as POSIX asks */
	if (align < sizeof(void *) || (align & (align - 1)))
		return EINVAL;
	count();
	void *p = __libc_memalign(align, size);
	if (!p)
		return ENOMEM;
	*out = p;
	return 0;
}

uint64_t bench_alloc_count(void)
{
	return atomic_load_explicit(&allocs, memory_order_relaxed);
}
#else
uint64_t bench_alloc_count(void)
{
	return 0;
}
#endif

int bench_alloc_counting(void)
{
#ifdef RT_BENCH_COUNTING
	return 1;
#else
	return 0;
#endif
}
