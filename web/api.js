// api.js - the dashboard's client of this origin's REST API (/v1/...).
//
// Contract: every call resolves with the parsed answer (JSON, or an ArrayBuffer for binary
// bodies, null for 204) or rejects with an ApiProblem whose message is the API's own
// `detail` (RFC 9457 problem+json) or a sentence about the network; callers show that
// message as it is. The bearer token (when the server has one) is kept in session storage
// and sent on every call; a 401 calls api.onUnauthorized so the page can ask for it.
// Uploads go through XMLHttpRequest because fetch() reports no upload progress.
// Cost: one HTTP request per call; pollJob() one request per interval until the job ends.

/** An error answer of the API (RFC 9457 problem+json) or of the network. */
export class ApiProblem extends Error {
  constructor(status, detail, problem) {
    super(detail);
    this.status = status;
    this.problem = problem || null;
  }
}

export const sleep = (ms) => new Promise((r) => setTimeout(r, ms));

export const api = {
  token: sessionStorage.getItem('driftlab-token') || '',
  /** Called on every 401 answer. */
  onUnauthorized: () => {},

  setToken(token) {
    this.token = token;
    sessionStorage.setItem('driftlab-token', token);
  },
  headers(extra) {
    const hd = Object.assign({}, extra || {});
    if (this.token) hd.Authorization = `Bearer ${this.token}`;
    return hd;
  },
  /** The ApiProblem of a failed fetch() response. */
  async problemOf(res) {
    const type = res.headers.get('content-type') || '';
    let problem = null;
    let detail = `${res.status} ${res.statusText}`;
    try {
      if (type.includes('json')) {
        problem = await res.json();
        if (problem && problem.detail) detail = problem.detail;
      } else {
        const text = await res.text();
        if (text) detail = text;
      }
    } catch (_) {
      /* keep the status line */
    }
    if (res.status === 401) this.onUnauthorized();
    return new ApiProblem(res.status, detail, problem);
  },
  async request(method, url, body) {
    const init = { method, headers: this.headers() };
    if (body !== undefined) {
      init.headers['Content-Type'] = 'application/json';
      init.body = JSON.stringify(body);
    }
    let res;
    try {
      res = await fetch(url, init);
    } catch (e) {
      throw new ApiProblem(0, `the server did not answer (${e.message}); is driftlab still running?`);
    }
    if (!res.ok) throw await this.problemOf(res);
    if (res.status === 204) return null;
    const type = res.headers.get('content-type') || '';
    return type.includes('json') ? res.json() : res.arrayBuffer();
  },
  get(url) {
    return this.request('GET', url);
  },
  post(url, body) {
    return this.request('POST', url, body);
  },
  del(url) {
    return this.request('DELETE', url);
  },

  /**
   * POSTs a multipart form; onProgress(loaded, total|null) during the upload and
   * onSent() once the last byte left. Returns {done, abort}: done resolves with the
   * 201 body, or rejects with an ApiProblem (the API's detail, or cancelled/network).
   */
  upload(url, form, { onProgress, onSent } = {}) {
    const xhr = new XMLHttpRequest();
    const done = new Promise((resolve, reject) => {
      xhr.open('POST', url);
      for (const [k, v] of Object.entries(this.headers())) xhr.setRequestHeader(k, v);
      xhr.responseType = 'json';
      xhr.upload.onprogress = (ev) => {
        if (onProgress) onProgress(ev.loaded, ev.lengthComputable ? ev.total : null);
      };
      xhr.upload.onload = () => {
        if (onSent) onSent();
      };
      xhr.onload = () => {
        const body = xhr.response;
        if (xhr.status === 201) resolve(body);
        else {
          if (xhr.status === 401) this.onUnauthorized();
          reject(new ApiProblem(xhr.status, (body && body.detail) || `${xhr.status} ${xhr.statusText}`, body));
        }
      };
      xhr.onerror = () => reject(new ApiProblem(0, 'the upload failed: the server did not answer'));
      xhr.onabort = () => reject(new ApiProblem(0, 'upload cancelled'));
      xhr.send(form);
    });
    return { done, abort: () => xhr.abort() };
  },

  /** Polls GET /v1/jobs/{id} until the job has ended; onUpdate(job) after every answer. */
  async pollJob(jobId, onUpdate) {
    for (;;) {
      const job = await this.get(`/v1/jobs/${jobId}`);
      if (onUpdate) onUpdate(job);
      if (job.status !== 'queued' && job.status !== 'running') return job;
      await sleep(250);
    }
  },

  /** Downloads a URL with the token header (a link cannot carry it) as a Blob. */
  async blob(url) {
    let res;
    try {
      res = await fetch(url, { headers: this.headers() });
    } catch (e) {
      throw new ApiProblem(0, `the server did not answer (${e.message}); is driftlab still running?`);
    }
    if (!res.ok) throw await this.problemOf(res);
    return res.blob();
  },
};
