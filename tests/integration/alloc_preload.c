/* LD_PRELOAD shim for test_noalloc: counts malloc, calloc and realloc
 * calls of the process and writes "ALLOCS N" to stderr at exit. */
#include <dlfcn.h>
#include <stdio.h>
#include <stdlib.h>
#include <unistd.h>

static long count;
static void *(*real_malloc)(size_t);
static void *(*real_calloc)(size_t, size_t);
static void *(*real_realloc)(void *, size_t);

/* dlsym itself may calloc before real_calloc is known */
static _Alignas(16) char early[1 << 16];
static size_t early_used;

void *malloc(size_t n)
{
	if (!real_malloc)
		real_malloc = (void *(*)(size_t))dlsym(RTLD_NEXT, "malloc");
	__atomic_add_fetch(&count, 1, __ATOMIC_RELAXED);
	return real_malloc(n);
}

void *calloc(size_t a, size_t b)
{
	if (!real_calloc) {
		void *p = early + early_used;
		early_used += (a * b + 15) & ~(size_t)15;
		return early_used <= sizeof early ? p : NULL;
	}
	__atomic_add_fetch(&count, 1, __ATOMIC_RELAXED);
	return real_calloc(a, b);
}

void *realloc(void *p, size_t n)
{
	if (!real_realloc)
		real_realloc = (void *(*)(void *, size_t))dlsym(RTLD_NEXT, "realloc");
	__atomic_add_fetch(&count, 1, __ATOMIC_RELAXED);
	return real_realloc(p, n);
}

void free(void *p)
{
	static void (*real_free)(void *);
	if ((char *)p >= early && (char *)p < early + sizeof early)
		return;
	if (!real_free)
		real_free = (void (*)(void *))dlsym(RTLD_NEXT, "free");
	real_free(p);
}

__attribute__((constructor)) static void init(void)
{
	real_calloc = (void *(*)(size_t, size_t))dlsym(RTLD_NEXT, "calloc");
}

__attribute__((destructor)) static void report(void)
{
	char b[64];
	int k = snprintf(b, sizeof b, "ALLOCS %ld\n", count);
	if (write(2, b, (size_t)k) < 0)
		return;
}
