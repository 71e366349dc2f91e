#include "rd_cookie.h"

#include <errno.h>
#include <netinet/in.h>
#include <string.h>
#include <sys/random.h>

#define ROTL(x, b) (uint64_t)(((x) << (b)) | ((x) >> (64 - (b))))
#define SIPROUND                                                                                   \
	do {                                                                                       \
		v0 += v1;                                                                          \
		v1 = ROTL(v1, 13);                                                                 \
		v1 ^= v0;                                                                          \
		v0 = ROTL(v0, 32);                                                                 \
		v2 += v3;                                                                          \
		v3 = ROTL(v3, 16);                                                                 \
		v3 ^= v2;                                                                          \
		v0 += v3;                                                                          \
		v3 = ROTL(v3, 21);                                                                 \
		v3 ^= v0;                                                                          \
		v2 += v1;                                                                          \
		v1 = ROTL(v1, 17);                                                                 \
		v1 ^= v2;                                                                          \
		v2 = ROTL(v2, 32);                                                                 \
	} while (0)

static uint64_t load64(const unsigned char *p)
{
	uint64_t v = 0;
	for (int i = 7; i >= 0; i--)
		v = (v << 8) | p[i];
	return v;
}

uint64_t rd_siphash(const uint64_t k[2], const void *data, size_t len)
{
	const unsigned char *in = data;
	uint64_t v0 = 0x736f6d6570736575ull ^ k[0];
	uint64_t v1 = 0x646f72616e646f6dull ^ k[1];
	uint64_t v2 = 0x6c7967656e657261ull ^ k[0];
	uint64_t v3 = 0x7465646279746573ull ^ k[1];
	size_t full = len & ~(size_t)7;
	for (size_t i = 0; i < full; i += 8) {
		uint64_t m = load64(in + i);
		v3 ^= m;
		SIPROUND;
		SIPROUND;
		v0 ^= m;
	}
	uint64_t b = (uint64_t)len << 56;
	for (size_t i = 0; i < (len & 7); i++)
		b |= (uint64_t)in[full + i] << (8 * i);
	v3 ^= b;
	SIPROUND;
	SIPROUND;
	v0 ^= b;
	v2 ^= 0xff;
	SIPROUND;
	SIPROUND;
	SIPROUND;
	SIPROUND;
	return v0 ^ v1 ^ v2 ^ v3;
}

static int draw(uint64_t k[2])
{
	unsigned char *p = (unsigned char *)k;
	size_t got = 0;
	while (got < 16) {
		ssize_t n = getrandom(p + got, 16 - got, 0);
		if (n < 0) {
			if (errno == EINTR)
				continue;
			return -1;
		}
		got += (size_t)n;
	}
	return 0;
}

int rd_cookie_init(rd_cookie_jar *j, int64_t now_s, rt_err *err)
{
	memset(j, 0, sizeof *j);
	if (draw(j->key[0]) || draw(j->key[1]))
		return rt_err_set(err, RT_ERR_IO, "getrandom: %s", strerror(errno));
	j->rotated_s = now_s;
	return 0;
}

void rd_cookie_tick(rd_cookie_jar *j, int64_t now_s)
{
	if (now_s - j->rotated_s < RD_COOKIE_ROTATE_S)
		return;
	uint64_t k[2];
	if (draw(k))
		return; /* keep the current secret; try again next tick */
	memcpy(j->key[1], j->key[0], sizeof k);
	memcpy(j->key[0], k, sizeof k);
	j->rotated_s = now_s;
}

/* Address, port and bucket, packed in a fixed layout (no padding bytes of
 * a sockaddr may reach the hash: they are not guaranteed to be zero). */
static uint64_t mac(const uint64_t k[2], const struct sockaddr *addr, socklen_t alen,
		    int64_t bucket)
{
	unsigned char m[32];
	size_t n = 0;
	memset(m, 0, sizeof m);
	if (addr->sa_family == AF_INET6 && alen >= (socklen_t)sizeof(struct sockaddr_in6)) {
		const struct sockaddr_in6 *a = (const struct sockaddr_in6 *)addr;
		m[n++] = 6;
		memcpy(m + n, &a->sin6_addr, 16);
		n += 16;
		memcpy(m + n, &a->sin6_port, 2);
		n += 2;
	} else if (addr->sa_family == AF_INET && alen >= (socklen_t)sizeof(struct sockaddr_in)) {
		const struct sockaddr_in *a = (const struct sockaddr_in *)addr;
		m[n++] = 4;
		memcpy(m + n, &a->sin_addr, 4);
		n += 4;
		memcpy(m + n, &a->sin_port, 2);
		n += 2;
	}
	for (int i = 0; i < 8; i++)
		m[n++] = (unsigned char)((uint64_t)bucket >> (8 * i));
	uint64_t c = rd_siphash(k, m, n);
	return c ? c : 1;
}

uint64_t rd_cookie_make(const rd_cookie_jar *j, const struct sockaddr *addr, socklen_t alen,
			int64_t now_s)
{
	return mac(j->key[0], addr, alen, now_s / RD_COOKIE_BUCKET_S);
}

int rd_cookie_check(const rd_cookie_jar *j, const struct sockaddr *addr, socklen_t alen,
		    int64_t now_s, uint64_t c)
{
	if (!c)
		return 0;
	int64_t b = now_s / RD_COOKIE_BUCKET_S;
	for (int k = 0; k < 2; k++)
		for (int64_t d = 0; d <= 1; d++)
			if (mac(j->key[k], addr, alen, b - d) == c)
				return 1;
	return 0;
}
